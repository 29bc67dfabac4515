#!/usr/bin/env bash
# The compose stack's throughput, measured as deploy/local-cluster.sh measures the same roles
# as processes on loopback: a fresh project (its own volumes) with ACTORS actors on CONFIG,
# measured for SECONDS after the first optimiser step, then taken down. Prints one JSON line:
# env steps/s (all actors), optimiser steps/s, the learner's busy ratio and the actors' mean
# policy lag in optimiser steps (policy versions are optimiser steps).
#   deploy/compose-throughput.sh [SECONDS=60] [ACTORS=2] [CONFIG=throughput.toml]
# Builds on whatever deploy/.env and the environment say (deploy/README.md, "Images").
set -euo pipefail
cd "$(dirname "$0")"
seconds=${1:-60}
actors=${2:-2}
export LALB_CONFIG=${3:-throughput.toml} LALB_ACTORS=$actors
export PROMETHEUS_PORT=${PROMETHEUS_PORT:-19090}
compose=(docker compose)
docker compose version >/dev/null 2>&1 || compose=(docker-compose)
project=lalb-throughput-$$
dc() { "${compose[@]}" -p "$project" "$@"; }
trap 'dc down -v -t 20 >/dev/null 2>&1 || true' EXIT
dc up -d --build >/dev/null 2>&1 || { dc up -d --build; exit 1; }

metric() { docker exec "$1" curl -sf --max-time 2 http://127.0.0.1:9464/metrics | awk -v n="$2" '$1 == n { print $2 }'; }
learner=$(dc ps -q learner)
mapfile -t actor_ids < <(dc ps -q actor)
sum_actors() {
  local total=0
  for a in "${actor_ids[@]}"; do total=$(echo "$total + $(metric "$a" "$1")" | bc -l); done
  echo "$total"
}
until [ "$(metric "$learner" lalb_learner_updates_total 2>/dev/null || echo 0)" != "0" ]; do sleep 0.5; done
t0=$(date +%s.%N); u0=$(metric "$learner" lalb_learner_updates_total); e0=$(sum_actors lalb_actor_env_steps_total)
sleep "$seconds"
t1=$(date +%s.%N); u1=$(metric "$learner" lalb_learner_updates_total); e1=$(sum_actors lalb_actor_env_steps_total)
busy=$(metric "$learner" lalb_learner_busy_ratio)
lag=$(echo "$(sum_actors lalb_actor_policy_lag_versions) / ${#actor_ids[@]}" | bc -l)
dt=$(echo "$t1 - $t0" | bc -l)
printf '{"mode": "compose", "actors": %d, "seconds": %.1f, "env_steps_per_s": %.1f, "updates_per_s": %.1f, "learner_busy_ratio": %.3f, "policy_lag_opt_steps": %.0f}\n' \
  "${#actor_ids[@]}" "$dt" "$(echo "($e1 - $e0) / $dt" | bc -l)" "$(echo "($u1 - $u0) / $dt" | bc -l)" "$busy" "$lag"
