# Multi-process training: the replay server (also the Zenoh router), the learner and the actors
# as separate containers over Zenoh, scraped by Prometheus.
#
#   cd deploy && docker compose up --build            # two actors
#   docker compose up -d --scale actor=4              # four: ids handed out by the replay server
#   docker compose run --rm eval                      # 100 targets through the running actors
#   docker compose --profile grafana up -d            # Grafana too, for who can pull its image
#
# Secure by default: the one-off `certs` service makes the run's CA and one credential per
# role (`lalb certs`) in volumes the first time, and each role mounts its own credential only.
# Every Zenoh link is mutual TLS; the replay server, as the router, lets each credential do
# what its role does and nothing else (deploy/README.md: the threat model).
#
# Prometheus: http://127.0.0.1:9090; Grafana: http://127.0.0.1:3000 (dashboard "lalb"; anyone
# on this host may view it, signing in as admin is needed to change it). Both listen on the
# host's loopback only. The run directory (replay snapshot, learner checkpoint, CSV) is the
# `runs` volume; `docker compose up` again resumes from it.
#
# Images: the defaults are public ones (rust, debian, prom/prometheus). Without a registry,
# deploy/base-image.sh makes local ones from Debian's packages and writes deploy/.env, which
# sets BUILDER_IMAGE, BASE_IMAGE, PROMETHEUS_IMAGE and LALB_BUILD=prebuilt (deploy/README.md).
# LALB_CONFIG picks the run config inside the image (default: the setting that learns here).
x-lalb: &lalb
  build:
    context: ..
    dockerfile: deploy/Dockerfile
    args:
      BUILDER_IMAGE: ${BUILDER_IMAGE:-rust:1.95-bookworm}
      BASE_IMAGE: ${BASE_IMAGE:-debian:bookworm-slim}
      LALB_BUILD: ${LALB_BUILD:-source}
  image: lalb:latest
  restart: unless-stopped
  stop_signal: SIGTERM
  stop_grace_period: 60s
  # Logs: the binary's default (its own crates at info, Zenoh's warnings); RUST_LOG overrides.
  volumes:
    - runs:/runs

# What the learner and the actors add: they wait for the router, and answer on /metrics.
x-client: &client
  depends_on:
    replay:
      condition: service_healthy
    certs:
      condition: service_completed_successfully
  healthcheck:
    test: ["CMD", "curl", "-sf", "http://127.0.0.1:9464/metrics"]
    interval: 5s
    retries: 12

services:
  # One-off: the CA and the credentials, made once and kept (a second run changes nothing).
  # `docker compose run --rm certs --renew` issues them all again from the same CA; restart
  # the roles after it.
  certs:
    <<: *lalb
    restart: "no"
    entrypoint: ["lalb", "certs", "--out=/certs", "--router-host=replay"]
    command: []
    volumes:
      - certs-ca:/certs
      - certs-replay:/certs/replay
      - certs-learner:/certs/learner
      - certs-actor:/certs/actor
      - certs-eval:/certs/eval

  replay:
    <<: *lalb
    depends_on:
      certs:
        condition: service_completed_successfully
    command:
      - replay
      - --config=/configs/${LALB_CONFIG:-demonstrations-long.toml}
      - --mode=router
      - --listen=tls/0.0.0.0:7447
      - --credentials=/credentials
      - --metrics=0.0.0.0:9464
      - --run-dir=/runs/lalb
      - --resume
    volumes:
      - runs:/runs
      - certs-replay:/credentials:ro
    healthcheck:
      test: ["CMD", "curl", "-sf", "http://127.0.0.1:9464/metrics"]
      interval: 5s
      retries: 12

  learner:
    <<: [*lalb, *client]
    command:
      - learner
      - --config=/configs/${LALB_CONFIG:-demonstrations-long.toml}
      - --mode=client
      - --connect=tls/replay:7447
      - --credentials=/credentials
      - --connect-timeout-s=60
      - --metrics=0.0.0.0:9464
      - --run-dir=/runs/lalb
      - --resume
    volumes:
      - runs:/runs
      - certs-learner:/credentials:ro

  # One service, any number of containers: each asks the replay server for its id.
  actor:
    <<: [*lalb, *client]
    scale: ${LALB_ACTORS:-2}
    command:
      - actor
      - --config=/configs/${LALB_CONFIG:-demonstrations-long.toml}
      - --mode=client
      - --connect=tls/replay:7447
      - --credentials=/credentials
      - --connect-timeout-s=60
      - --metrics=0.0.0.0:9464
      - --id=auto
    # The shared actor credential: every container of the service is an actor of the run.
    volumes:
      - certs-actor:/credentials:ro

  # One-off: `docker compose run --rm eval` sends 100 random targets to the running actors
  # and prints the Table 4 row (the set is generated with seed 1, like docs/results' t100).
  eval:
    <<: *lalb
    restart: "no"
    profiles: ["eval"]
    depends_on:
      replay:
        condition: service_healthy
    volumes:
      - certs-eval:/credentials:ro
    entrypoint: ["sh", "-c"]
    command:
      - >-
        lalb targets generate --env train --count 100 --seed 1 -o /tmp/targets.csv &&
        lalb eval --cluster --mode client --connect tls/replay:7447 --credentials /credentials
        --targets /tmp/targets.csv --config /configs/${LALB_CONFIG:-demonstrations-long.toml}

  prometheus:
    image: ${PROMETHEUS_IMAGE:-prom/prometheus:v2.53.0}
    restart: unless-stopped
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus:/prometheus
    ports:
      - "127.0.0.1:${PROMETHEUS_PORT:-9090}:9090"

  grafana:
    image: grafana/grafana:11.1.0
    restart: unless-stopped
    profiles: ["grafana"]
    environment:
      # Visitors may look; changing anything takes the admin's sign-in.
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:-admin}
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/lalb.json
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
    ports:
      - "127.0.0.1:3000:3000"
    depends_on:
      - prometheus

volumes:
  runs:
  prometheus:
  # The CA's key stays in certs-ca, which only the certs service mounts.
  certs-ca:
  certs-replay:
  certs-learner:
  certs-actor:
  certs-eval:
