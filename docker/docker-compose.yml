# A coma-dist cluster with monitoring, on one Docker host. From the repository root:
#   docker-compose -f docker/docker-compose.yml up --build --scale worker=4
# Prometheus: http://127.0.0.1:9090   Grafana: http://127.0.0.1:3000 (dashboard "coma-dist")
# Host ports are published on 127.0.0.1 only. To let workers on other machines join, publish
# 5555-5557 on all interfaces and turn on CURVE (cluster.curve=true --keys-dir, see `coma keys`).
version: "3.8"

x-coma-image: &coma-image
  image: coma-dist:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile

services:
  learner:
    <<: *coma-image
    command: coma-learner configs/3m.yaml cluster.host=0.0.0.0 --metrics-port 9100 --run-dir /runs/3m
    volumes:
      - runs:/runs
    expose:
      - "5555-5557"
      - "9100"
    ports:
      - "127.0.0.1:5555-5557:5555-5557"
      - "127.0.0.1:9100:9100"

  # Scale with --scale worker=N: no container_name and no host ports, so replicas never clash.
  # Prometheus finds every replica through the service's DNS name (docker/prometheus.yml).
  worker:
    <<: *coma-image
    command: coma-worker --learner learner --metrics-port 9101
    depends_on:
      - learner
    restart: on-failure
    expose:
      - "9101"

  prometheus:
    image: prom/prometheus:v2.53.0
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:9090:9090"
    depends_on:
      - learner

  grafana:
    image: grafana/grafana:11.1.0
    environment:
      # Local viewing without a login; published on loopback only.
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /etc/grafana/dashboards/coma.json
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/etc/grafana/dashboards:ro
    ports:
      - "127.0.0.1:3000:3000"
    depends_on:
      - prometheus

volumes:
  runs:
  prometheus-data:
