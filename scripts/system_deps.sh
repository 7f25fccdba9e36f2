#!/usr/bin/env bash
# Debian packages the tests need: a real Prometheus server (+ promtool), docker-compose (to validate the
# compose files; no engine is needed), systemd-analyze (to verify the units), and ip, tc and iptables for the
# network-namespace hosts (tests/learner/test_netns_hosts.py). Installed only when missing.
# The Python checkers for the Kubernetes manifests come from scripts/tools.sh.
set -euo pipefail
need=()
command -v prometheus >/dev/null 2>&1 || need+=(prometheus)
command -v promtool >/dev/null 2>&1 || need+=(prometheus)
command -v docker-compose >/dev/null 2>&1 || need+=(docker-compose)
command -v systemd-analyze >/dev/null 2>&1 || need+=(systemd)
command -v ip >/dev/null 2>&1 || need+=(iproute2)
command -v tc >/dev/null 2>&1 || need+=(iproute2)
command -v iptables >/dev/null 2>&1 || need+=(iptables)
[ ${#need[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null 2>&1; then
  echo "scripts/system_deps.sh: missing ${need[*]} and cannot apt-get install them (not root or no apt);" \
       "the tests that need them will skip (and fail under CI)" >&2
  exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends $(printf '%s\n' "${need[@]}" | sort -u) >/dev/null
