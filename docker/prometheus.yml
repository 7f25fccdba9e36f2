# Prometheus for docker/docker-compose.yml (one host) and docker/docker-stack.yml (Swarm): the learner by
# its service name, every worker replica through DNS. For daemons outside Docker (systemd units on several
# hosts) see the static and file_sd examples in docs/deploy.md.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

# Alerting rules (docker/alerts.yml, mounted beside this file; a relative path is read from this file's folder).
rule_files:
  - alerts.yml

scrape_configs:
  - job_name: coma-learner
    static_configs:
      - targets: ["learner:9100"]

  # `tasks.worker` answers with one A record per worker replica, so scaling needs no edit here: Swarm
  # names a service's tasks so, and the compose file gives its worker containers that alias.
  - job_name: coma-worker
    dns_sd_configs:
      - names: [tasks.worker]
        type: A
        port: 9101
        refresh_interval: 15s
