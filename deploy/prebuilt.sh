#!/usr/bin/env bash
# Puts the host's release build of `lalb` into deploy/prebuilt/, where deploy/Dockerfile takes
# it with LALB_BUILD=prebuilt (deploy/base-image.sh sets that in deploy/.env). Builds it first
# (seconds when the release build is warm; `cargo test --release` leaves it warm).
#   deploy/prebuilt.sh
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/lalb-target}"
cargo build --release --locked --bin lalb
mkdir -p deploy/prebuilt
# Without its line tables (most of its 390 MB; symbols stay for backtraces): an image of
# tens of MB, built in seconds.
objcopy --strip-debug "$CARGO_TARGET_DIR/release/lalb" deploy/prebuilt/lalb.tmp
install -m 0755 deploy/prebuilt/lalb.tmp deploy/prebuilt/lalb && rm deploy/prebuilt/lalb.tmp
echo "deploy/prebuilt/lalb: $("deploy/prebuilt/lalb" --version)"
