#!/usr/bin/env bash
# The compose stack for real, not part of .ci/run (about 10 minutes of a 2-core machine): on a machine that reaches
# Debian's packages and PyPI but no image registry, as root.
#
#   bash scripts/check_deploy.sh        # DEPLOY_T_MAX=300000 for a shorter run (the win-rate check may then fail)
#
# 1. a Docker engine: installs docker.io, docker-compose and debootstrap from Debian when missing and starts
#    dockerd when none answers (and stops it again at the end);
# 2. two local base images made with debootstrap + docker import: Debian's python3 with a venv (the coma-dist
#    base) and Debian's prometheus package; docker/wheelhouse/ filled by pip download of the image's pins;
# 3. docker/Dockerfile built with --network none on that base (BASE_IMAGE, PACKAGES_FROM=wheelhouse);
# 4. docker/docker-compose.yml up with docker/docker-compose.check.yml (only the images change, and the learner's
#    threads and t_max), two workers, Prometheus; Grafana has no image to be made here, so its dashboard's queries
#    are asked of Prometheus;
# 5. Prometheus scrapes the learner and every worker, loads every alert rule, answers the dashboard's queries;
# 6. a worker container's process is killed (SIGKILL from the host, as the kernel's OOM killer would: `docker kill`
#    counts as a stop by hand, which no restart policy undoes), then the learner's after its first checkpoint; the
#    restart policies bring both back, the learner resumes its checkpoint and every worker rejoins;
# 7. the run finishes: the learner and the workers exit 0, metrics.jsonl has no duplicated, missing or
#    out-of-order row, every checkpoint loads (torch weights_only), final greedy win rate >= DEPLOY_MIN_WIN_RATE;
# 8. teardown: `docker-compose down -v`, then nothing of the project may be left (container, network, volume).
#
# It prints what it measured and exits non-zero on any failure. Every address it uses belongs to the compose
# network it made (the containers) or is 127.0.0.1 (Prometheus, published there). Cached between runs under
# DEPLOY_WORK (default /var/tmp/coma-check-deploy): the base images stay in the engine (DEPLOY_REBUILD_BASE=1
# makes them again), the wheels in docker/wheelhouse/ (git-ignored).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
WORK=${DEPLOY_WORK:-/var/tmp/coma-check-deploy}
PROJECT=${DEPLOY_PROJECT:-coma-check}
WORKERS=${DEPLOY_WORKERS:-2}
MIN_WIN=${DEPLOY_MIN_WIN_RATE:-0.9}
RUN_TIMEOUT=${DEPLOY_RUN_TIMEOUT_S:-1500}
export COMA_CHECK_T_MAX=${DEPLOY_T_MAX:-1000000}
export COMA_CHECK_IMAGE=coma-check/coma-dist:check
export COMA_CHECK_PROMETHEUS_IMAGE=coma-check/prometheus:bookworm
BASE=coma-check/python:3.11-bookworm
COMPOSE=(docker-compose -p "$PROJECT" -f docker/docker-compose.yml -f docker/docker-compose.check.yml)
PROBE=(python3 scripts/deploy_probe.py)
T0=$(date +%s)
STARTED_ENGINE=""
COMPOSE_UP=""
MEASURED=()

say() { echo "check_deploy [$(($(date +%s) - T0))s]: $*"; }
fail() {
  echo "check_deploy: FAIL: $*" >&2
  exit 1
}
measured() {
  MEASURED+=("$*")
  say "$*"
}

cleanup() {
  local rc=$? left
  trap - EXIT INT TERM
  if [ -n "$COMPOSE_UP" ]; then
    "${COMPOSE[@]}" logs --no-color >"$WORK/compose.log" 2>&1 || true
    "${COMPOSE[@]}" down -v --remove-orphans --timeout 30 >"$WORK/down.log" 2>&1 || true
    left=$(
      label="label=com.docker.compose.project=$PROJECT"
      docker container ls -q --all --filter "$label" | sed 's/^/container /'
      docker network ls -q --filter "$label" | sed 's/^/network /'
      docker volume ls -q --filter "$label" | sed 's/^/volume /'
    )
    if [ -n "$left" ]; then
      echo "check_deploy: FAIL: left behind after docker-compose down: $(echo "$left" | tr '\n' ' ')" >&2
      rc=1
    else
      say "teardown: no container, network or volume of project $PROJECT left (the daemons' logs: $WORK/compose.log)"
    fi
  fi
  if [ -n "$STARTED_ENGINE" ]; then
    kill "$STARTED_ENGINE" 2>/dev/null && wait "$STARTED_ENGINE" 2>/dev/null || true
    say "stopped the dockerd this script started"
  fi
  if [ "${#MEASURED[@]}" -gt 0 ]; then
    echo "check_deploy: measured"
    printf '  %s\n' "${MEASURED[@]}"
  fi
  if [ "$rc" -eq 0 ]; then echo "check_deploy: ok in $(($(date +%s) - T0))s"; else echo "check_deploy: failed (exit $rc)" >&2; fi
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

need() { # command, Debian package
  command -v "$1" >/dev/null && return
  say "installing $2 from Debian"
  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$2"; } >"$WORK/apt-$2.log" 2>&1 ||
    fail "apt-get install $2 failed (log $WORK/apt-$2.log)"
}

start_engine() {
  need dockerd docker.io
  need docker-compose docker-compose
  need debootstrap debootstrap
  docker info >/dev/null 2>&1 && return
  say "no Docker engine answers: starting dockerd (log $WORK/dockerd.log)"
  dockerd >"$WORK/dockerd.log" 2>&1 &
  STARTED_ENGINE=$!
  for _ in $(seq 60); do
    docker info >/dev/null 2>&1 && return
    kill -0 "$STARTED_ENGINE" 2>/dev/null || break
    sleep 1
  done
  fail "the Docker engine did not start: $(tail -n 1 "$WORK/dockerd.log") (log $WORK/dockerd.log)"
}

# A Debian bookworm image from Debian's packages alone: debootstrap NAME INCLUDE SETUP_FUNCTION [docker import --change ...]
make_image() {
  local name=$1 include=$2 setup=$3 dir
  shift 3
  if [ -z "${DEPLOY_REBUILD_BASE:-}" ] && docker image inspect "$name" >/dev/null 2>&1; then
    say "base image $name: already made"
    return
  fi
  dir="$WORK/rootfs-$(echo "$name" | tr '/:' '__')"
  rm -rf "$dir"
  local start=$SECONDS
  debootstrap --variant=minbase --include="$include" bookworm "$dir" >"$dir.log" 2>&1 ||
    fail "debootstrap for $name failed (log $dir.log)"
  "$setup" "$dir"
  rm -rf "$dir"/var/cache/apt/archives/*.deb "$dir"/var/lib/apt/lists/*
  tar -C "$dir" -c . | docker import "$@" - "$name" >/dev/null
  rm -rf "$dir"
  measured "base image $name: debootstrap + import in $((SECONDS - start))s, $(image_size "$name")"
}
image_size() { docker image inspect -f '{{.Size}}' "$1" | awk '{printf "%.0f MB", $1 / 1e6}'; }
python_base() { chroot "$1" /usr/bin/python3 -m venv /opt/py; }
prometheus_base() { mkdir -p "$1/prometheus" && chroot "$1" chown prometheus:prometheus /prometheus; }

fill_wheelhouse() {
  local pip=(python3 -m pip) start=$SECONDS
  if ! python3 -m pip --version >/dev/null 2>&1; then
    [ -x "$WORK/venv/bin/pip" ] || python3 -m venv "$WORK/venv" || fail "python3 has no pip and no venv module"
    pip=("$WORK/venv/bin/pip")
  fi
  python3 -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
print('\n'.join(p['dependencies'] + p['optional-dependencies']['viz']))" >"$WORK/requirements.txt"
  # The image's interpreter (Debian bookworm's CPython 3.11) and its glibc decide the wheels, not this host's.
  "${pip[@]}" download --quiet --disable-pip-version-check --only-binary :all: --dest docker/wheelhouse \
    --python-version 3.11 --implementation cp --abi cp311 --platform manylinux_2_28_x86_64 \
    --platform manylinux2014_x86_64 -c docker/constraints.txt "torch==2.13.0" -r "$WORK/requirements.txt" \
    "setuptools>=68" >"$WORK/wheelhouse.log" 2>&1 || fail "pip download into docker/wheelhouse failed (log $WORK/wheelhouse.log)"
  compgen -G "docker/wheelhouse/torch-2.13.0+cpu-*.whl" >/dev/null ||
    fail "docker/wheelhouse has no CPU torch 2.13.0 wheel (pip found: $(ls docker/wheelhouse | grep '^torch-' || echo none))"
  measured "wheelhouse: $(ls docker/wheelhouse/*.whl | wc -l) wheels, $(du -sm docker/wheelhouse | cut -f1) MB in $((SECONDS - start))s"
}

build_image() {
  local start=$SECONDS
  DOCKER_BUILDKIT=0 docker build --network none -f docker/Dockerfile --build-arg "BASE_IMAGE=$BASE" \
    --build-arg PACKAGES_FROM=wheelhouse -t "$COMA_CHECK_IMAGE" . >"$WORK/build.log" 2>&1 ||
    fail "docker build failed: $(tail -n 3 "$WORK/build.log" | tr '\n' ' ') (log $WORK/build.log)"
  measured "image $COMA_CHECK_IMAGE: built with --network none in $((SECONDS - start))s, $(image_size "$COMA_CHECK_IMAGE")"
}

container() { "${COMPOSE[@]}" ps -q "$1" | sed -n "${2:-1}p"; }
state() { docker inspect -f "$1" "$2"; }
learner_t_env() { docker logs --tail 40 "$(container learner)" 2>&1 | grep -o 't_env [0-9,]*' | tail -n 1 | tr -dc 0-9; }

wait_t_env() { # at least N env steps trained, or fail after the run's timeout
  local want=$1 deadline=$((SECONDS + RUN_TIMEOUT)) now
  while now=$(learner_t_env) && [ "${now:-0}" -lt "$want" ]; do
    [ "$SECONDS" -lt "$deadline" ] || fail "the learner did not reach t_env $want in ${RUN_TIMEOUT}s (last: ${now:-none})"
    sleep 2
  done
  echo "${now:-0}"
}

# SIGKILL a container's main process from the host; wait until its restart policy has it running again.
crash_and_wait_restart() {
  local id=$1 what=$2 before pid deadline
  before=$(state '{{.RestartCount}}' "$id")
  pid=$(state '{{.State.Pid}}' "$id")
  [ "$pid" -gt 0 ] || fail "$what is not running (state $(state '{{.State.Status}}' "$id"))"
  kill -KILL "$pid"
  deadline=$((SECONDS + 120))
  until [ "$(state '{{.RestartCount}} {{.State.Running}}' "$id")" = "$((before + 1)) true" ]; do
    [ "$SECONDS" -lt "$deadline" ] || fail "$what was not restarted by its policy within 120s ($(state '{{.State.Status}} exit {{.State.ExitCode}} restarts {{.RestartCount}}' "$id"))"
    sleep 0.5
  done
}

joined_since() { # the learner's log since a time holds a join that made N workers connected
  docker logs --since "$1" "$(container learner)" 2>&1 | grep -qE "joined \(.*; $2 connected\)"
}

wait_rejoined() { # SINCE TIMEOUT: every worker connected again, as the learner logs it
  local deadline=$((SECONDS + $2))
  until joined_since "$1" "$WORKERS"; do
    [ "$SECONDS" -lt "$deadline" ] || fail "the learner did not log $WORKERS workers connected again within $2s"
    sleep 1
  done
}

kill_worker() {
  local id t start since
  id=$(container worker 1)
  t=$(wait_t_env "$((COMA_CHECK_T_MAX / 5))")
  since=$(date -u +%Y-%m-%dT%H:%M:%S)
  start=$SECONDS
  crash_and_wait_restart "$id" "worker container $(state '{{.Name}}' "$id" | tr -d /)"
  local back=$((SECONDS - start))
  wait_rejoined "$since" 120
  measured "worker SIGKILL at t_env $t: restarted by its policy after ${back}s, $WORKERS workers connected again after $((SECONDS - start))s"
}

kill_learner() {
  local id t start since resumed
  id=$(container learner)
  t=$(wait_t_env "$((COMA_CHECK_T_MAX / 2))")
  since=$(date -u +%Y-%m-%dT%H:%M:%S)
  start=$SECONDS
  crash_and_wait_restart "$id" "learner container"
  local back=$((SECONDS - start)) deadline=$((SECONDS + 120))
  until resumed=$(docker logs --since "$since" "$id" 2>&1 | grep -o 'resumed from t_env [0-9,]*' | tr -dc 0-9) && [ -n "$resumed" ]; do
    [ "$SECONDS" -lt "$deadline" ] || fail "the restarted learner did not resume a checkpoint: $(docker logs --since "$since" --tail 3 "$id" 2>&1 | tr '\n' ' ')"
    sleep 1
  done
  wait_rejoined "$since" 180
  measured "learner SIGKILL at t_env $t: restarted after ${back}s, resumed from t_env $resumed (lost $((t - resumed)) env steps since its checkpoint), $WORKERS workers rejoined after $((SECONDS - start))s"
}

wait_finished() { # the learner exits 0 (on-failure leaves it down), then every worker exits 0
  local id deadline=$((SECONDS + RUN_TIMEOUT)) status
  id=$(container learner)
  until status=$(state '{{.State.Status}} {{.State.ExitCode}}' "$id") && [ "$status" = "exited 0" ]; do
    [ "$SECONDS" -lt "$deadline" ] || fail "the learner did not finish in ${RUN_TIMEOUT}s (state $status, t_env $(learner_t_env))"
    sleep 3
  done
  measured "learner: $(docker logs --tail 5 "$id" 2>&1 | grep -o 'done: .*' | tail -n 1) (restarts: $(state '{{.RestartCount}}' "$id"))"
  for n in $(seq "$WORKERS"); do
    id=$(container worker "$n")
    deadline=$((SECONDS + 90))
    until status=$(state '{{.State.Status}} {{.State.ExitCode}}' "$id") && [ "$status" = "exited 0" ]; do
      [ "$SECONDS" -lt "$deadline" ] || fail "worker $n did not exit 0 after the run finished (state $status)"
      sleep 2
    done
  done
  measured "workers: all $WORKERS exited 0 once the run finished"
}

probe() { # a deploy_probe.py question to Prometheus; its answer measured, or the failure
  local out
  out=$("${PROBE[@]}" "$@" 2>&1) || fail "prometheus: ${out#FAIL: }"
  measured "prometheus: $out"
}

check_run_dir() {
  local figures
  figures=$(docker run --rm --network none -v "${PROJECT}_runs:/runs:ro" \
    -v "$ROOT/scripts/deploy_probe.py:/probe/deploy_probe.py:ro" "$COMA_CHECK_IMAGE" \
    python /probe/deploy_probe.py run-dir /runs/3m --min-win-rate "$MIN_WIN" 2>&1) || fail "run directory: $figures"
  measured "run directory /runs/3m: $figures"
}

[ "$(id -u)" -eq 0 ] || {
  echo "check_deploy: needs root (apt-get, dockerd, debootstrap, chroot)" >&2
  exit 2
}
mkdir -p "$WORK"
start_engine
measured "engine: Docker $(docker version -f '{{.Server.Version}}'), $(docker info -f '{{.Driver}}, cgroup v{{.CgroupVersion}}'), $(docker-compose version --short)"
make_image "$BASE" python3,python3-venv,passwd,ca-certificates python_base \
  --change 'ENV PATH=/opt/py/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' --change 'CMD ["python3"]'
make_image "$COMA_CHECK_PROMETHEUS_IMAGE" prometheus,wget prometheus_base --change 'USER prometheus' \
  --change 'WORKDIR /prometheus' --change 'EXPOSE 9090' --change 'ENTRYPOINT ["/usr/bin/prometheus"]' \
  --change 'CMD ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus"]'
fill_wheelhouse
build_image

"${COMPOSE[@]}" down -v --remove-orphans >/dev/null 2>&1 || true # a previous run's leftovers
COMPOSE_UP=1
start=$SECONDS
"${COMPOSE[@]}" up -d --scale "worker=$WORKERS" learner worker prometheus >"$WORK/up.log" 2>&1 ||
  fail "docker-compose up failed: $(tail -n 3 "$WORK/up.log" | tr '\n' ' ') (log $WORK/up.log)"
measured "compose up (keys, learner healthy, $WORKERS workers, Prometheus) in $((SECONDS - start))s, t_max $COMA_CHECK_T_MAX"
probe targets --workers "$WORKERS" --timeout 180
probe rules docker/alerts.yml
kill_worker
sleep 15 # samples behind every rate() of the dashboard, the restarted worker's included
probe dashboard docker/grafana/dashboards/coma.json
measured "health: learner $(state '{{.State.Health.Status}}' "$(container learner)"), workers $(for n in $(seq "$WORKERS"); do state '{{.State.Health.Status}}' "$(container worker "$n")"; done | sort | uniq -c | xargs)"
kill_learner
wait_finished
check_run_dir
