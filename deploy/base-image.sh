#!/usr/bin/env bash
# Makes the base images of the deployment from Debian's packages, for a machine that can build
# images but cannot pull them (no container registry), and points deploy/.env at them:
#
#   lalb-base/debian:bookworm      Debian 12, minimal, with curl and CA certificates: the image
#                                  the `lalb` image is built on (deploy/Dockerfile's BASE_IMAGE)
#   lalb-base/prometheus:bookworm  the same with Debian's prometheus package, run as `nobody`
#                                  like prom/prometheus (the compose file's PROMETHEUS_IMAGE)
#
#   deploy/base-image.sh [MIRROR]        (as root: debootstrap; MIRROR default deb.debian.org)
#
# deploy/.env then makes `docker compose build` copy the host's release binary into the image
# (LALB_BUILD=prebuilt, deploy/prebuilt.sh puts it there) instead of compiling in a rust image.
# A machine with a registry needs none of this: the compose file's defaults are the public
# rust, debian and prom/prometheus images. Delete deploy/.env to go back to them.
set -euo pipefail
cd "$(dirname "$0")"
mirror=${1:-http://deb.debian.org/debian}
suite=bookworm

for tool in debootstrap docker; do
  command -v "$tool" >/dev/null || { echo "base-image.sh: $tool is not installed (apt-get install $tool)" >&2; exit 2; }
done
[ "$(id -u)" = 0 ] || { echo "base-image.sh: debootstrap needs root" >&2; exit 2; }
docker info >/dev/null 2>&1 || { echo "base-image.sh: no Docker daemon answers (docker info)" >&2; exit 2; }

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mkdir "$work/cache"

# Roots from Debian's packages; the package cache is shared, so the second downloads only what
# it adds. minbase: dpkg, apt and the essential packages, no init system.
root() {
  local name=$1 include=$2
  echo "== debootstrap $suite into $name (with $include)"
  debootstrap --variant=minbase --cache-dir="$work/cache" --include="$include" \
    "$suite" "$work/$name" "$mirror" >"$work/$name.log" 2>&1 \
    || { tail -20 "$work/$name.log" >&2; exit 1; }
  # What an image does not need: the package lists, documentation, man pages.
  rm -rf "$work/$name"/var/lib/apt/lists/* "$work/$name"/var/cache/apt/*.bin \
    "$work/$name"/usr/share/doc/* "$work/$name"/usr/share/man/*
}

root debian ca-certificates,curl
echo "== docker import lalb-base/debian:$suite"
tar -C "$work/debian" --numeric-owner -c . | docker import \
  --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  --change 'CMD ["bash"]' - "lalb-base/debian:$suite" >/dev/null

root prometheus ca-certificates,curl,prometheus
# prom/prometheus's layout: config in /etc/prometheus, data in /prometheus, run as nobody.
mkdir -p "$work/prometheus/prometheus"
chown 65534:65534 "$work/prometheus/prometheus"
echo "== docker import lalb-base/prometheus:$suite"
tar -C "$work/prometheus" --numeric-owner -c . | docker import \
  --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  --change 'USER nobody' \
  --change 'WORKDIR /prometheus' \
  --change 'EXPOSE 9090' \
  --change 'ENTRYPOINT ["/usr/bin/prometheus"]' \
  --change 'CMD ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus"]' \
  - "lalb-base/prometheus:$suite" >/dev/null

# deploy/.env: compose reads it from this folder. Only these keys are rewritten; a user's own
# settings in the file (LALB_CONFIG, say) stay.
keys='^(LALB_BUILD|BUILDER_IMAGE|BASE_IMAGE|PROMETHEUS_IMAGE)='
{
  [ -f .env ] && grep -Ev "$keys" .env || true
  echo "LALB_BUILD=prebuilt"
  echo "BUILDER_IMAGE=lalb-base/debian:$suite"
  echo "BASE_IMAGE=lalb-base/debian:$suite"
  echo "PROMETHEUS_IMAGE=lalb-base/prometheus:$suite"
} >"$work/env"
mv "$work/env" .env
docker images --filter reference='lalb-base/*' --format '{{.Repository}}:{{.Tag}} {{.Size}}'
echo "deploy/.env now builds on them; next: deploy/prebuilt.sh, then docker compose up --build"
