# Multi-process training: the replay server (also the Zenoh router), the learner and two actors
# as separate containers over Zenoh, scraped by Prometheus and shown by Grafana.
#
#   cd deploy && docker compose up --build
#
# Grafana: http://localhost:3000 (dashboard "lalb", no login); Prometheus: http://localhost:9090.
# The run directory (replay snapshot, learner checkpoint) is the `runs` volume; `docker compose
# up` again resumes from it. More actors: copy an actor service with the next --id and add its
# target to prometheus.yml. Test targets go to the running actors from a one-off container:
#
#   docker compose run --rm eval
#
# LALB_CONFIG picks the run config inside the image (default: the setting that learns here).
x-lalb: &lalb
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  image: lalb:latest
  restart: unless-stopped
  stop_signal: SIGTERM
  stop_grace_period: 60s
  environment:
    RUST_LOG: info
  volumes:
    - runs:/runs

# What the learner and the actors add: they wait for the router.
x-client: &client
  depends_on:
    replay:
      condition: service_healthy
  healthcheck:
    test: ["CMD", "curl", "-sf", "http://127.0.0.1:9464/metrics"]
    interval: 5s
    retries: 12

services:
  replay:
    <<: *lalb
    command:
      - replay
      - --config=/configs/${LALB_CONFIG:-demonstrations-long.toml}
      - --mode=router
      - --listen=tcp/0.0.0.0:7447
      - --metrics=0.0.0.0:9464
      - --run-dir=/runs/lalb
      - --resume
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
      - --connect=tcp/replay:7447
      - --connect-timeout-s=60
      - --metrics=0.0.0.0:9464
      - --run-dir=/runs/lalb
      - --resume

  actor-0:
    <<: [*lalb, *client]
    command:
      - actor
      - --config=/configs/${LALB_CONFIG:-demonstrations-long.toml}
      - --mode=client
      - --connect=tcp/replay:7447
      - --connect-timeout-s=60
      - --metrics=0.0.0.0:9464
      - --id=0

  actor-1:
    <<: [*lalb, *client]
    command:
      - actor
      - --config=/configs/${LALB_CONFIG:-demonstrations-long.toml}
      - --mode=client
      - --connect=tcp/replay:7447
      - --connect-timeout-s=60
      - --metrics=0.0.0.0:9464
      - --id=1

  # One-off: `docker compose run --rm eval` sends 100 random targets to the running actors
  # and prints the Table 4 row (the set is generated with seed 1, like docs/results' t100).
  eval:
    <<: *lalb
    restart: "no"
    profiles: ["eval"]
    depends_on:
      replay:
        condition: service_healthy
    entrypoint: ["sh", "-c"]
    command:
      - >-
        lalb targets generate --env train --count 100 --seed 1 -o /tmp/targets.csv &&
        lalb eval --cluster --mode client --connect tcp/replay:7447 --targets /tmp/targets.csv
        --config /configs/${LALB_CONFIG:-demonstrations-long.toml}

  prometheus:
    image: prom/prometheus:v2.53.0
    restart: unless-stopped
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
    ports:
      - "9090:9090"

  grafana:
    image: grafana/grafana:11.1.0
    restart: unless-stopped
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Admin
      GF_AUTH_DISABLE_LOGIN_FORM: "true"
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/lalb.json
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
    ports:
      - "3000:3000"
    depends_on:
      - prometheus

volumes:
  runs:
