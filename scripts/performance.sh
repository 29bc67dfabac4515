#!/usr/bin/env bash
# lalb's benches beside their anchors (../shared/anchors), interleaved rounds on this machine.
#
#   scripts/performance.sh [OUT_DIR]        # default runs/performance-<date>
#
# Environment: LALB (the lalb binary; default the release build), PY (the anchors' Python, made
# by ../shared/anchors/setup.sh), ANCHORS (their directory), ROUNDS (default 3).
# Each round runs, one after the other: the FMA peak (torch's largest square matmul), lalb's
# learner bench, PyTorch SAC at 49 and 82 inputs, lalb's replay bench at 1,000,000, SB3's
# HerReplayBuffer filled to 1,000,000, then `lalb train` with one actor (configs/throughput.toml)
# and the bare update loop right after it. One file per measurement and round.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/performance-$(date +%Y%m%d-%H%M%S)}
LALB=${LALB:-${CARGO_TARGET_DIR:-target}/release/lalb}
PY=${PY:-$HOME/.cache/lalb-anchors/venv/bin/python}
ANCHORS=${ANCHORS:-../shared/anchors}
ROUNDS=${ROUNDS:-3}
for need in "$LALB" "$PY" "$ANCHORS/bench_her.py"; do
  [ -e "$need" ] || { echo "missing: $need (see docs/results/performance.md)" >&2; exit 1; }
done
mkdir -p "$OUT"
export OMP_WAIT_POLICY=PASSIVE ANCHOR_RESULTS="$OUT/anchors"

peak() {
  "$PY" - "$1" <<'PYEOF'
import json, sys, time, torch
threads = int(sys.argv[1]); torch.set_num_threads(threads)
n = 2048; a, b = torch.randn(n, n), torch.randn(n, n)
for _ in range(3): a @ b
best = float("inf")
for _ in range(10):
    t0 = time.perf_counter(); a @ b; best = min(best, time.perf_counter() - t0)
print(json.dumps({"what": f"torch {torch.__version__} f32 matmul {n}x{n}, best of 10",
                  "threads": threads, "gflop_per_s": round(2 * n**3 / best / 1e9, 1)}))
PYEOF
}

for r in $(seq 1 "$ROUNDS"); do
  echo "== round $r of $ROUNDS"
  for t in 1 2; do peak "$t" > "$OUT/r$r-peak-t$t.json"; done
  "$LALB" bench learner --backend flex --updates 300 --json > "$OUT/r$r-lalb-learner.json"
  "$PY" "$ANCHORS/bench_sac_inputs.py" > "$OUT/r$r-torch-sac.json"
  "$LALB" bench replay --episodes 50 --json > "$OUT/r$r-lalb-replay.json"
  (cd "$ANCHORS" && "$PY" bench_her.py --repeats 1 --episodes 100 --batches 200) > "$OUT/r$r-sb3-her.log"
  mv "$ANCHOR_RESULTS"/her*.json "$OUT/r$r-sb3-her.json"
  "$LALB" train --config configs/throughput.toml --episodes 12 --actors 1 --out "$OUT/r$r-train" > "$OUT/r$r-train.log" 2>&1
  "$LALB" bench learner --backend flex --threads 2 --algorithm sac --updates 300 --json > "$OUT/r$r-lalb-learner-after-train.json"
done
echo "results in $OUT; scripts/performance-summary.py $OUT prints the table"
