# Prometheus for docker/docker-compose.yml: the learner by name, every worker replica by DNS.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: coma-learner
    static_configs:
      - targets: ["learner:9100"]

  # Docker's DNS answers the service name with one A record per replica, so
  # `--scale worker=N` is picked up without editing this file.
  - job_name: coma-worker
    dns_sd_configs:
      - names: [worker]
        type: A
        port: 9101
        refresh_interval: 15s
