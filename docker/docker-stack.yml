# A coma-dist cluster across the hosts of a Docker Swarm (docs/deploy.md, "Swarm"):
#
#   docker stack deploy -c docker/docker-stack.yml coma
#
# Before the first deploy (once): push the image to a registry every node can pull from and set
# COMA_IMAGE (default coma-dist:0.1.0), label the learner's node, and create the secrets from `coma keys`:
#
#   docker node update --label-add coma.learner=true gpu-box
#   coma keys keys --clients swarm
#   cat keys/allowed/*.key > keys/allowed.keys
#   docker secret create coma_server_key_secret keys/server.key_secret
#   docker secret create coma_allowed_keys keys/allowed.keys
#   docker secret create coma_server_key keys/server.key
#   docker secret create coma_client_key keys/clients/swarm.key_secret
#   openssl rand -base64 24 | docker secret create grafana_admin_password -
#
# Nothing of the learner is published: workers reach it over the `coma` overlay network, which is
# encrypted (IPsec between nodes) on top of CURVE. The only published port is Grafana's 3000 (login
# required, anonymous access off); Swarm publishes it on every node, so firewall it to operators.
# Prometheus is reached through Grafana (or `docker service update --publish-add 9090:9090 coma_prometheus`).

x-coma-service: &coma-service
  image: ${COMA_IMAGE:-coma-dist:0.1.0}
  networks: [coma]

services:
  learner:
    <<: *coma-service
    command: >-
      coma-learner configs/3m.yaml --bind 0.0.0.0
      --server-key /run/secrets/coma_server_key_secret --allowed /run/secrets/coma_allowed_keys
      --resume auto --threads 4 --metrics-port 9100 --metrics-bind 0.0.0.0 --run-dir /runs/3m
    environment:
      COMA_HEALTH_PORT: "9100"
    volumes:
      - runs:/runs
    secrets:
      - source: coma_server_key_secret
        target: coma_server_key_secret
        uid: "10001"
        gid: "10001"
        mode: 0400
      - source: coma_allowed_keys
        target: coma_allowed_keys
        uid: "10001"
        gid: "10001"
        mode: 0400
    healthcheck:
      # Swarm replaces an unhealthy task: liveness only (/healthz), so a learner is never killed while it
      # is still loading a checkpoint
      test: ["CMD", "coma", "health", "--port", "9100", "--timeout", "5"]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 180s
    stop_grace_period: 60s
    deploy:
      replicas: 1
      placement:
        # the run directory (volume `runs`) lives on this node
        constraints: [node.labels.coma.learner == true]
      restart_policy:
        condition: on-failure
        delay: 10s
      update_config:
        order: stop-first
      resources:
        limits:
          cpus: "4"
          memory: 8G
        reservations:
          cpus: "4"
          memory: 4G

  worker:
    <<: *coma-service
    command: >-
      coma-worker --learner learner
      --server-key /run/secrets/coma_server_key --client-key /run/secrets/coma_client_key
      --threads 1 --metrics-port 9101 --metrics-bind 0.0.0.0
    environment:
      COMA_HEALTH_PORT: "9101"
    secrets:
      - source: coma_server_key
        target: coma_server_key
        uid: "10001"
        gid: "10001"
        mode: 0400
      - source: coma_client_key
        target: coma_client_key
        uid: "10001"
        gid: "10001"
        mode: 0400
    healthcheck:
      test: ["CMD", "coma", "health", "--port", "9101", "--timeout", "5"]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 60s
    stop_grace_period: 20s
    deploy:
      replicas: 8
      # on-failure: a worker exits 0 only when the run has finished; it waits through learner restarts
      restart_policy:
        condition: on-failure
        delay: 5s
      resources:
        limits:
          cpus: "1"
          memory: 2G
        reservations:
          cpus: "1"
          memory: 512M

  prometheus:
    image: prom/prometheus:v2.53.0
    networks: [coma, monitoring]
    configs:
      - source: prometheus_config
        target: /etc/prometheus/prometheus.yml
      - source: prometheus_alerts
        target: /etc/prometheus/alerts.yml
    volumes:
      - prometheus-data:/prometheus
    deploy:
      replicas: 1
      placement:
        constraints: [node.role == manager]
      restart_policy:
        condition: any
      resources:
        limits:
          cpus: "1"
          memory: 1G

  grafana:
    image: grafana/grafana:11.1.0
    networks: [monitoring]
    environment:
      GF_SECURITY_ADMIN_USER: admin
      GF_SECURITY_ADMIN_PASSWORD__FILE: /run/secrets/grafana_admin_password
      GF_AUTH_ANONYMOUS_ENABLED: "false"
      GF_USERS_ALLOW_SIGN_UP: "false"
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /etc/grafana/dashboards/coma.json
    secrets:
      - source: grafana_admin_password
        target: grafana_admin_password
        uid: "472"
        gid: "0"
        mode: 0400
    configs:
      - source: grafana_datasource
        target: /etc/grafana/provisioning/datasources/prometheus.yml
      - source: grafana_dashboards
        target: /etc/grafana/provisioning/dashboards/dashboards.yml
      - source: grafana_dashboard_coma
        target: /etc/grafana/dashboards/coma.json
    volumes:
      - grafana-data:/var/lib/grafana
    ports:
      - target: 3000
        published: 3000
        protocol: tcp
        mode: ingress
    deploy:
      replicas: 1
      placement:
        constraints: [node.role == manager]
      restart_policy:
        condition: any
      resources:
        limits:
          cpus: "1"
          memory: 512M

networks:
  coma:
    driver: overlay
    driver_opts:
      encrypted: "true"
  monitoring:
    driver: overlay
    driver_opts:
      encrypted: "true"

volumes:
  runs:
  prometheus-data:
  grafana-data:

secrets:
  coma_server_key_secret:
    external: true
  coma_allowed_keys:
    external: true
  coma_server_key:
    external: true
  coma_client_key:
    external: true
  grafana_admin_password:
    external: true

configs:
  prometheus_config:
    file: ./prometheus.yml
  prometheus_alerts:
    file: ./alerts.yml
  grafana_datasource:
    file: ./grafana/provisioning/datasources/prometheus.yml
  grafana_dashboards:
    file: ./grafana/provisioning/dashboards/dashboards.yml
  grafana_dashboard_coma:
    file: ./grafana/dashboards/coma.json
