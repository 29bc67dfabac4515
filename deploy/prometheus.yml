# Prometheus scrape config of deploy/docker-compose.yml: every role serves /metrics on port
# 9464 of its container. The actors are found by DNS: the compose network's DNS answers the
# service name `actor` with every container of it, so `--scale actor=N` needs no edit here.
global:
  scrape_interval: 5s
  evaluation_interval: 5s
scrape_configs:
  - job_name: replay
    static_configs:
      - targets: ["replay:9464"]
  - job_name: learner
    static_configs:
      - targets: ["learner:9464"]
  - job_name: actor
    dns_sd_configs:
      - names: ["actor"]
        type: A
        port: 9464
        refresh_interval: 5s
