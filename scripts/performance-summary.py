#!/usr/bin/env python3
"""The table of docs/results/performance.md from a scripts/performance.sh directory: medians
over rounds, each lalb figure beside its anchor of the same rounds and their ratio."""
import csv
import glob
import json
import os
import statistics
import sys

out = sys.argv[1] if len(sys.argv) > 1 else sys.exit("usage: performance-summary.py OUT_DIR")
SAC_GFLOP = 0.706  # matrix products of one SAC update at 82 inputs, batch 256, 256-256


def rounds(kind):
    files = sorted(glob.glob(os.path.join(out, f"r*-{kind}.json")))
    return [json.load(open(f)) for f in files]


def med(values):
    values = [v for v in values if v is not None]
    return statistics.median(values), min(values), max(values), len(values)


def fig(values, fmt="{:.1f}"):
    m, lo, hi, n = med(values)
    return f"{fmt.format(m)} ({fmt.format(lo)}–{fmt.format(hi)})", m


def lalb_rate(r, algorithm, threads):
    return next(u["updates_per_s"] for u in r["updates"]
                if u["backend"] == "flex" and u["algorithm"] == algorithm and u["threads"] == threads)


learner, torch_sac, replay, her = (rounds(k) for k in ("lalb-learner", "torch-sac", "lalb-replay", "sb3-her"))
peak2 = [r["gflop_per_s"] for r in rounds("peak-t2")]
peak1 = [r["gflop_per_s"] for r in rounds("peak-t1")]
rows = []
for threads in (1, 2):
    s, sm = fig([lalb_rate(r, "sac", threads) for r in learner])
    t, tm = fig([r[f"obs82_threads{threads}"]["median"] for r in torch_sac])
    rows.append((f"SAC updates/s, batch 256, 256-256, 82 inputs, {threads} thread(s)", s, f"PyTorch {t}", f"{sm / tm:.2f}×"))
for threads in (1, 2):
    s, sm = fig([lalb_rate(r, "td3", threads) for r in learner])
    rows.append((f"TD3 updates/s, {threads} thread(s)", s, "—", "—"))
p2, p2m = fig(peak2)
p1, p1m = fig(peak1)
sac2 = med([lalb_rate(r, "sac", 2) for r in learner])[0]
rows.append(("FMA limit: torch f32 matmul 2048², GFLOP/s (1 thread; 2 threads)", "—", f"{p1}; {p2}", "—"))
rows.append((f"SAC at 2 threads as a share of that limit ({SAC_GFLOP} GFLOP per update)",
             f"{100 * sac2 * SAC_GFLOP / p2m:.0f} %", "—", "goal ≥ 75 %"))
i, im = fig([r["ingest_ms_sampled"] for r in replay], "{:.2f}")
h, hm = fig([1e3 * 500 / r["her"]["full_1e6_buffer"]["add_transitions_per_s_wall"] for r in her], "{:.2f}")
rows.append(("replay at 1,000,000, ingest one 500-step episode (k 10, sampled look-back k_h 30), ms", i, f"SB3 HER add {h}", f"{hm / im:.1f}× faster"))
s, sm = fig([r["sample_256_us"] for r in replay])
a, am = fig([1e6 / r["her"]["full_1e6_buffer"]["sample_256_batches_per_s_wall"] for r in her], "{:.0f}")
rows.append(("replay at 1,000,000, sample 256, µs (sampled mode)", s, f"SB3 HER {a}", f"{am / sm:.0f}× faster"))
s, _ = fig([r["sample_256_us_indexed"] for r in replay])
rows.append(("the same, indexed mode, µs", s, "—", "—"))
def train_rate(run):
    """Optimiser steps per second of a `lalb train` run after the warm-up (metrics.csv)."""
    rows = [r for r in csv.DictReader(open(os.path.join(run, "metrics.csv"))) if int(r["opt_steps"]) > 0]
    first, last = rows[0], rows[-1]
    return (int(last["opt_steps"]) - int(first["opt_steps"])) / (float(last["wall_s"]) - float(first["wall_s"]))


trains = sorted(glob.glob(os.path.join(out, "r*-train")))
after = rounds("lalb-learner-after-train")
if trains and after:
    t, tm = fig([train_rate(d) for d in trains])
    b, bm = fig([lalb_rate(r, "sac", 2) for r in after])
    ratios = [train_rate(d) / lalb_rate(r, "sac", 2) for d, r in zip(trains, after)]
    q, _ = fig([100 * x for x in ratios], "{:.0f}")
    rows.append(("`lalb train`, 1 actor, SAC updates/s after the warm-up; the bare loop right after it",
                 t, f"lalb bench learner {b}", f"{q} % (goal ≥ 90 %)"))
print("| work | lalb, median (range) | anchor, same rounds | ratio |")
print("|---|---|---|---|")
for r in rows:
    print("| " + " | ".join(r) + " |")
print(f"\n{len(learner)} rounds; {out}")
