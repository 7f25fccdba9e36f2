# A coma-dist cluster with monitoring on ONE Docker host. From the repository root:
#
#   docker-compose -f docker/docker-compose.yml up --build --scale worker=4
#   docker-compose -f docker/docker-compose.yml run --rm keys "cat /grafana-secret/admin_password"  # Grafana's
#
# GPU learner: add -f docker/docker-compose.gpu.yml. Several hosts: docker/docker-stack.yml (Swarm) or
# docker/k8s/ (Kubernetes); docs/deploy.md has all of them.
#
# Security: CURVE is on. The one-shot `keys` service runs `coma keys` as uid 10001 into the `keys` volume
# the first time (and never again), so the files belong to the containers' user: nothing to chmod. Only the
# learner mounts `keys` (the server secret and the allow-list); the workers mount `worker-keys`, into which
# the same service copies the server's public key and the workers' client pair, so no worker container holds
# the server secret. The replicas of `worker` share that one client pair (compose cannot hand each replica its
# own; revoking it revokes them all: per-host keys are the systemd and Swarm recipes'). The learner's ZMQ
# ports are not published on the host at all (workers reach it on the compose network); only Prometheus
# (9090) and Grafana (3000) are, on 127.0.0.1. The daemons' /metrics, /healthz and /readyz are
# unauthenticated and listen on 0.0.0.0 inside the compose network only.
#
# Grafana: the same one-shot service makes a random admin password once, in the `grafana-secret` volume that
# only it and Grafana mount; Grafana reads it from the file (GF_SECURITY_ADMIN_PASSWORD__FILE), so neither the
# environment nor `docker-compose config` shows it. Log in as admin; anonymous access is off.
# Prometheus finds every worker replica through the `tasks.worker` alias (docker/prometheus.yml), the same
# name Swarm gives the replicas, so one Prometheus config serves both files.

x-coma-image: &coma-image
  image: coma-dist:0.1.0
  build:
    context: ..
    dockerfile: docker/Dockerfile

services:
  # Makes the CURVE key set once (server pair, one client pair "worker" shared by the replicas, allowed/), copies
  # what a worker needs into worker-keys, and makes Grafana's admin password once.
  keys:
    <<: *coma-image
    user: "10001:10001"
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >-
        (test -f /keys/server.key_secret || coma keys /keys --clients worker)
        && mkdir -p /worker-keys/clients
        && cp -p /keys/server.key /worker-keys/
        && cp -p /keys/clients/worker.key /keys/clients/worker.key_secret /worker-keys/clients/
        && (test -f /grafana-secret/admin_password
        || python3 -c "import secrets; print(secrets.token_urlsafe(24))" > /grafana-secret/admin_password)
    volumes:
      - keys:/keys
      - worker-keys:/worker-keys
      - grafana-secret:/grafana-secret
    restart: "no"
    healthcheck:
      disable: true

  learner:
    <<: *coma-image
    # Threads match the CPU limit. A finished run exits 0 and stays down; a crashed one restarts and
    # `--resume auto` continues its last checkpoint (a fresh run when there is none).
    command: >-
      coma-learner configs/3m.yaml --bind 0.0.0.0 --keys-dir /keys --resume auto --threads 2
      --metrics-port 9100 --metrics-bind 0.0.0.0 --run-dir /runs/3m
    restart: on-failure
    cpus: 2
    mem_limit: 4g
    environment:
      COMA_HEALTH_PORT: "9100"
    volumes:
      - runs:/runs
      - keys:/keys:ro
    expose:
      - "5555-5557"
      - "9100"
    depends_on:
      keys:
        condition: service_completed_successfully
    healthcheck:
      # ready = bound and serving; the workers wait for it
      test: ["CMD", "coma", "health", "--port", "9100", "--ready", "--timeout", "5"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 120s
    stop_grace_period: 60s  # SIGTERM: the learner checkpoints, says goodbye, exits 0

  # Scale with --scale worker=N: no container_name and no host ports, so replicas never clash.
  # on-failure: a worker exits 0 only when the learner's run has finished; through a learner stop, restart or
  # crash it stays up and reconnects by itself; a worker stopped by a signal mid-run exits 143 and comes back.
  worker:
    <<: *coma-image
    command: >-
      coma-worker --learner learner --keys-dir /worker-keys --client-name worker --threads 1
      --metrics-port 9101 --metrics-bind 0.0.0.0
    restart: on-failure
    cpus: 1
    mem_limit: 2g
    environment:
      COMA_HEALTH_PORT: "9101"
    volumes:
      - worker-keys:/worker-keys:ro
    expose:
      - "9101"
    networks:
      default:
        aliases:
          - tasks.worker
    depends_on:
      keys:
        condition: service_completed_successfully
      learner:
        condition: service_healthy
    healthcheck:
      # alive = the main loop ticks (/healthz); a worker between sessions is alive but not ready
      test: ["CMD", "coma", "health", "--port", "9101", "--timeout", "5"]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 60s
    stop_grace_period: 20s

  prometheus:
    image: prom/prometheus:v2.53.0
    restart: unless-stopped
    cpus: 1
    mem_limit: 1g
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./alerts.yml:/etc/prometheus/alerts.yml:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:9090:9090"
    depends_on:
      - learner
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:9090/-/ready"]
      interval: 30s
      timeout: 10s
      retries: 3

  grafana:
    image: grafana/grafana:11.1.0
    restart: unless-stopped
    cpus: 1
    mem_limit: 512m
    environment:
      GF_SECURITY_ADMIN_USER: admin
      GF_SECURITY_ADMIN_PASSWORD__FILE: /grafana-secret/admin_password
      GF_AUTH_ANONYMOUS_ENABLED: "false"
      GF_USERS_ALLOW_SIGN_UP: "false"
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /etc/grafana/dashboards/coma.json
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/etc/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
      - grafana-secret:/grafana-secret:ro
    ports:
      - "127.0.0.1:3000:3000"
    depends_on:
      prometheus:
        condition: service_started
      keys:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:3000/api/health"]
      interval: 30s
      timeout: 10s
      retries: 3

volumes:
  runs:
  keys:
  worker-keys:
  grafana-secret:
  prometheus-data:
  grafana-data:
