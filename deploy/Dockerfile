# The `lalb` binary, for every role of deploy/docker-compose.yml. Build context: the repository
# root (`docker compose` sets it). The release build takes about 15 minutes on 2 cores.
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin lalb && cp target/release/lalb /usr/local/bin/lalb

FROM debian:bookworm-slim
# curl for the health checks (`/metrics` of each role).
RUN apt-get update \
    && apt-get install -y --no-install-recommends curl ca-certificates \
    && rm -rf /var/lib/apt/lists/*
COPY --from=build /usr/local/bin/lalb /usr/local/bin/lalb
COPY configs /configs
WORKDIR /runs
ENTRYPOINT ["lalb"]
