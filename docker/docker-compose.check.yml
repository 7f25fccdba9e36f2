# scripts/check_deploy.sh's override of docker/docker-compose.yml, for a machine that reaches no image registry:
# only what cannot come from one changes. The coma-dist image is the one the script built (a debootstrapped base,
# packages from docker/wheelhouse/); Prometheus is Debian's `prometheus` package in a debootstrapped image (an
# older release than the prom/prometheus tag the stack names, the one whose promtool the suite checks the rules
# with); the learner runs one torch thread (and one CPU) beside two workers of 16 battles on a 2-core machine,
# for COMA_CHECK_T_MAX env steps (default: configs/3m.yaml's 1M). Grafana has no package in Debian or PyPI, so the
# script does not start it and asks Prometheus the dashboard's queries instead.
#
#   docker-compose -p coma-check -f docker/docker-compose.yml -f docker/docker-compose.check.yml \
#       up -d --scale worker=2 learner worker prometheus

x-check-image: &check-image
  image: ${COMA_CHECK_IMAGE:-coma-check/coma-dist:check}

services:
  keys:
    <<: *check-image

  learner:
    <<: *check-image
    cpus: 1
    command: >-
      coma-learner configs/3m.yaml --bind 0.0.0.0 --keys-dir /keys --resume auto --threads 1
      --metrics-port 9100 --metrics-bind 0.0.0.0 --run-dir /runs/3m
      t_max=${COMA_CHECK_T_MAX:-1000000}

  # The main job's 32 battles split over the two workers, as the local cluster splits them: 32 each would make
  # the learner's batches twice as large (learner.max_batch_episodes), so half the updates per env step.
  worker:
    <<: *check-image
    command: >-
      coma-worker --learner learner --keys-dir /worker-keys --client-name worker --threads 1
      --metrics-port 9101 --metrics-bind 0.0.0.0 --envs 16

  prometheus:
    image: ${COMA_CHECK_PROMETHEUS_IMAGE:-coma-check/prometheus:bookworm}
