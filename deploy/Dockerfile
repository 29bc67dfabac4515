# The `lalb` image, for every role of deploy/docker-compose.yml. Build context: the repository
# root (the compose file sets it). The binary comes one of two ways (LALB_BUILD):
#
#   source    (the default) compiled here, in BUILDER_IMAGE (rust:1.95-bookworm). The
#             dependencies are compiled in a layer of their own, keyed on the manifests and
#             Cargo.lock only, so after a change to lalb's code a rebuild compiles lalb's crates
#             and nothing else. Works with the classic builder and with BuildKit.
#   prebuilt  copied from deploy/prebuilt/lalb, which deploy/prebuilt.sh fills with the host's
#             release build: for a machine that cannot pull images, where deploy/base-image.sh
#             makes BUILDER_IMAGE and BASE_IMAGE from Debian's packages (no Rust in them).
ARG BUILDER_IMAGE=rust:1.95-bookworm
ARG BASE_IMAGE=debian:bookworm-slim

FROM ${BUILDER_IMAGE} AS build
ARG LALB_BUILD=source
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY proto/Cargo.toml proto/
COPY actor/Cargo.toml actor/
COPY learner/Cargo.toml learner/
COPY replay-server/Cargo.toml replay-server/
COPY figures/Cargo.toml figures/
COPY run/Cargo.toml run/
COPY eval/Cargo.toml eval/
COPY experiment/Cargo.toml experiment/
COPY bench/Cargo.toml bench/
COPY net/Cargo.toml net/
COPY train/Cargo.toml train/
COPY envelope/Cargo.toml envelope/
# Patched dependencies (the root Cargo.toml's [patch.crates-io]) are dependencies: in this layer.
COPY vendor/ vendor/
# The dependency layer: every target the manifests name, as an empty file, then the build.
RUN if [ "$LALB_BUILD" = source ]; then \
      for f in src/main.rs proto/src/lib.rs actor/src/lib.rs learner/src/lib.rs \
               replay-server/src/lib.rs figures/src/lib.rs run/src/lib.rs eval/src/lib.rs \
               experiment/src/lib.rs bench/src/lib.rs net/src/lib.rs train/src/lib.rs \
               envelope/src/lib.rs actor/benches/sim.rs \
               learner/benches/learner.rs replay-server/benches/replay.rs; do mkdir -p "$(dirname "$f")"; echo 'fn main() {}' > "$f"; done \
      && cargo build --release --locked --bin lalb \
      && rm -rf src proto/src actor/src learner/src replay-server/src figures/src run/src \
                eval/src experiment/src bench/src net/src train/src envelope/src */benches; \
    fi
COPY . .
# Sources copied keep their own times, older than the empty files' build: touched, so cargo
# compiles them.
RUN case "$LALB_BUILD" in \
      source) find . -name '*.rs' -not -path './target/*' -exec touch {} + \
              && cargo build --release --locked --bin lalb \
              && install -m 0755 target/release/lalb /usr/local/bin/lalb ;; \
      prebuilt) test -x deploy/prebuilt/lalb \
              || { echo "LALB_BUILD=prebuilt: no deploy/prebuilt/lalb; run deploy/prebuilt.sh" >&2; exit 2; } \
              && install -m 0755 deploy/prebuilt/lalb /usr/local/bin/lalb ;; \
      *) echo "LALB_BUILD=$LALB_BUILD: give source or prebuilt" >&2; exit 2 ;; \
    esac && lalb --version

FROM ${BASE_IMAGE}
# What changes least first, so a rebuild after a code change redoes the last layer only.
# curl for the health checks (each role's /metrics); deploy/base-image.sh's image has it.
RUN command -v curl >/dev/null || { apt-get update \
      && apt-get install -y --no-install-recommends curl ca-certificates \
      && rm -rf /var/lib/apt/lists/*; } \
    && mkdir -p /runs /credentials /certs/replay /certs/learner /certs/actor /certs/eval \
    && chown -R 10001:10001 /runs /credentials /certs
# Not root: the roles need nothing of it. /runs (the run volume) is this user's.
USER 10001:10001
ENV HOME=/runs
WORKDIR /runs
ENTRYPOINT ["lalb"]
COPY configs /configs
COPY --from=build /usr/local/bin/lalb /usr/local/bin/lalb
