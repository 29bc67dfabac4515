#!/usr/bin/env bash
# Runs a replay server (as the Zenoh router), a learner and N actors as separate processes on
# loopback for SECONDS, each with its own credential (`lalb certs`, in RUN_DIR/certs), then
# stops them with SIGTERM and prints the learner's and the actors' throughput from their
# /metrics endpoints (the fields of deploy/compose-throughput.sh, which measures the same as
# containers).
#   deploy/local-cluster.sh [SECONDS=60] [ACTORS=2] [CONFIG=configs/throughput.toml] [RUN_DIR]
set -euo pipefail
seconds=${1:-60}
actors=${2:-2}
config=${3:-configs/throughput.toml}
run_dir=${4:-$(mktemp -d)}
mkdir -p "$run_dir"
# The replay server and the learner refuse a directory holding their snapshot or checkpoint
# (they would write over it without --resume): a timing run wants a fresh one.
for held in replay.snapshot checkpoints/learner.ckpt; do
  if [ -e "$run_dir/$held" ]; then
    echo "local-cluster.sh: $run_dir holds $held from an earlier run; give a new RUN_DIR" >&2
    exit 2
  fi
done
lalb=${LALB:-${CARGO_TARGET_DIR:-target}/release/lalb}
router=tls/127.0.0.1:${ZENOH_PORT:-17447}
certs=$run_dir/certs
"$lalb" certs --out "$certs" --actors "$actors" >/dev/null
pids=()
trap 'kill -TERM "${pids[@]}" 2>/dev/null || true' EXIT

"$lalb" replay --config "$config" --listen "$router" --credentials "$certs/replay" \
  --metrics 127.0.0.1:9462 --run-dir "$run_dir" 2>"$run_dir/replay.log" &
pids+=($!)
until curl -sf 127.0.0.1:9462/metrics >/dev/null; do
  # A replay server that stopped (a bad config, a busy port) is said, not waited for.
  kill -0 "${pids[0]}" 2>/dev/null || { cat "$run_dir/replay.log" >&2; exit 1; }
  sleep 0.2
done
"$lalb" learner --config "$config" --connect "$router" --credentials "$certs/learner" \
  --metrics 127.0.0.1:9463 --run-dir "$run_dir" 2>"$run_dir/learner.log" &
pids+=($!)
for i in $(seq 0 $((actors - 1))); do
  "$lalb" actor --config "$config" --connect "$router" --credentials "$certs/actor-$i" \
    --metrics 127.0.0.1:$((9470 + i)) 2>"$run_dir/actor$i.log" &
  pids+=($!)
done

metric() { curl -sf "127.0.0.1:$1/metrics" | awk -v n="$2" '$1 == n { print $2 }'; }
sum_actors() {
  local total=0
  for i in $(seq 0 $((actors - 1))); do
    total=$(echo "$total + $(metric $((9470 + i)) "$1")" | bc -l)
  done
  echo "$total"
}
# Measure after the warm-up: from the first optimiser step to the end.
until [ "$(metric 9463 lalb_learner_updates_total)" != "0" ]; do sleep 0.5; done
t0=$(date +%s.%N); u0=$(metric 9463 lalb_learner_updates_total); e0=$(sum_actors lalb_actor_env_steps_total)
sleep "$seconds"
t1=$(date +%s.%N); u1=$(metric 9463 lalb_learner_updates_total); e1=$(sum_actors lalb_actor_env_steps_total)
busy=$(metric 9463 lalb_learner_busy_ratio)
lag=$(echo "$(sum_actors lalb_actor_policy_lag_versions) / $actors" | bc -l)
dt=$(echo "$t1 - $t0" | bc -l)
printf '{"mode": "processes", "actors": %d, "seconds": %.1f, "env_steps_per_s": %.1f, "updates_per_s": %.1f, "learner_busy_ratio": %.3f, "policy_lag_opt_steps": %.0f}\n' \
  "$actors" "$dt" "$(echo "($e1 - $e0) / $dt" | bc -l)" "$(echo "($u1 - $u0) / $dt" | bc -l)" "$busy" "$lag"
kill -TERM "${pids[@]}"
status=0
for p in "${pids[@]}"; do wait "$p" || status=$?; done
pids=()
exit "$status"
