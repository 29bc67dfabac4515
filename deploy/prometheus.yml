# Prometheus scrape config of deploy/docker-compose.yml: every role serves /metrics on port
# 9464 of its container (tests/deploy.rs checks these targets against the compose file).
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
    static_configs:
      - targets: ["actor-0:9464", "actor-1:9464"]
