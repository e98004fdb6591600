#!/usr/bin/env python3
"""int8 against fp32 on the synthetic occlusion benchmark, with paired intervals.

    python3 bench/int8_accuracy.py [--seeds 5,6,7,4242] [--work DIR] [--checkpoint CKPT]

Generates the bench preset at each seed (`ortrack synth --preset bench`), tracks it
with `ortrack eval` at `--precision fp32` and `--precision int8` (the bundled demo
model and its guards unless `--checkpoint` is given), and once more at fp32 on the
portable kernels (`ORTRACK_ENGINE_ISA=scalar`, the noise floor: outputs that differ
from fp32's by float32 summation order alone; `--no-floor` skips it), and at fp32
with its head maps perturbed by known relative amounts (`--perturb`, default
1e-4,1e-3,1e-2: `ortrack eval --perturb-maps`), scores them with
`ortrack analyze --json --per-sequence`, and prints, per seed and over all seeds:
AUC and Prec@20 of each run, the mean paired per-sequence difference
(run - fp32) with its 95% percentile bootstrap interval over sequences, the median
per-sequence difference, and how many sequences moved by more than 5 AUC points
(the tracker kept the target in one run and lost it in the other). `--json PATH`
also writes the numbers. Finished evaluations in `--work` are reused.

Standard library only. `--ortrack` names the binary (default: target/release/ortrack,
built with `cargo build --release` if missing).
"""

import argparse
import json
import os
import random
import statistics
import subprocess
from pathlib import Path

from common import ROOT, bootstrap_ci, ortrack_binary, sh

# The runs compared with fp32: name -> (precision, extra environment). `fp32_scalar`
# is fp32 again on the portable kernels: the same network to float32 rounding (its
# outputs differ from the vector kernels' by summation order, ~1e-6), so its
# differences from fp32 are the benchmark's noise floor, what rounding alone does
# to chaotic trajectories.
# `fp32_maps_EPS` is fp32 with every head-map value multiplied by `1 + EPS u`
# (`ortrack eval --perturb-maps`, `u` a reproducible hash in [-1, 1)): how far the
# benchmark moves from map changes of a known relative size, the yardstick for int8's.
RUNS = {
    "fp32": ("fp32", {}, []),
    "int8": ("int8", {}, []),
    "fp32_scalar": ("fp32", {"ORTRACK_ENGINE_ISA": "scalar"}, []),
}
FLIP = 5.0  # AUC points: a sequence that moved more than this changed trajectory


def per_sequence(bin_, root, results):
    """{precision: {sequence: (auc, prec@20)}} from `ortrack analyze` (percent)."""
    cmd = [bin_, "analyze", "--benchmark", "synth", "--root", root, "--json", "--per-sequence"]
    for p, d in results.items():
        cmd += ["--results", f"{d}={p}"]
    doc = json.loads(sh(cmd, capture_output=True, text=True).stdout)
    out = {}
    for p in results:
        seqs = doc["trackers"][p]["per_sequence"]
        out[p] = {s: (v["auc"], v["precision"]) for s, v in seqs.items()}
    return out


def summary(pairs, rng, resamples, name):
    """pairs: [(fp32 (auc, prec), run `name` (auc, prec))] over sequences."""
    d_auc = [b[0] - a[0] for a, b in pairs]
    d_prec = [b[1] - a[1] for a, b in pairs]
    return {
        "sequences": len(pairs),
        "auc": {p: statistics.fmean(x[i][0] for x in pairs) for i, p in enumerate(["fp32", name])},
        "precision": {p: statistics.fmean(x[i][1] for x in pairs) for i, p in enumerate(["fp32", name])},
        "auc_delta": statistics.fmean(d_auc),
        "auc_delta_ci95": bootstrap_ci(d_auc, resamples, rng),
        "precision_delta": statistics.fmean(d_prec),
        "precision_delta_ci95": bootstrap_ci(d_prec, resamples, rng),
        "auc_delta_median": statistics.median(d_auc),
        "flipped": {
            "down": sum(1 for v in d_auc if v < -FLIP),
            "up": sum(1 for v in d_auc if v > FLIP),
        },
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="5,6,7,4242")
    ap.add_argument("--work", default=str(ROOT / "target/int8_accuracy"))
    ap.add_argument("--checkpoint", help="checkpoint to evaluate (default: the bundled demo model)")
    ap.add_argument("--ortrack", help="the ortrack binary")
    ap.add_argument("--resamples", type=int, default=10000)
    ap.add_argument("--no-floor", action="store_true", help="skip the fp32_scalar noise-floor run")
    ap.add_argument("--perturb", default="1e-4,1e-3,1e-2",
                    help="relative map perturbations of fp32 to run beside int8 ('' for none)")
    ap.add_argument("--json", help="also write the numbers here")
    args = ap.parse_args()
    bin_ = ortrack_binary(args.ortrack)
    work = Path(args.work)
    seeds = [int(s) for s in args.seeds.split(",")]
    runs = {k: v for k, v in RUNS.items() if not (args.no_floor and k == "fp32_scalar")}
    for eps in filter(None, args.perturb.split(",")):
        runs[f"fp32_maps_{eps}"] = ("fp32", {}, ["--perturb-maps", eps])
    others = [k for k in runs if k != "fp32"]
    rng = random.Random(0)
    all_pairs = {k: [] for k in others}
    report = {"checkpoint": args.checkpoint or "bundled demo model", "seeds": {}}
    for seed in seeds:
        data = work / f"bench_{seed}"
        if not (data / "synth.json").exists():
            sh([bin_, "synth", "--preset", "bench", "--seed", seed, "--out", data, "--force"],
               stdout=subprocess.DEVNULL)
        results = {}
        for name, (precision, env, extra) in runs.items():
            out = work / "results" / name / f"bench_{seed}"
            cmd = [bin_, "eval", "--benchmark", "synth", "--root", data, "--output", out,
                   "--precision", precision, *extra]
            if args.checkpoint:
                cmd += ["--checkpoint", args.checkpoint]
            sh(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, **env})
            results[name] = out
        seq = per_sequence(bin_, data, results)
        report["seeds"][str(seed)] = {}
        for k in others:
            pairs = [(seq["fp32"][s], seq[k][s]) for s in sorted(seq["fp32"])]
            all_pairs[k] += pairs
            report["seeds"][str(seed)][k] = summary(pairs, rng, args.resamples, k)
    report["all"] = {k: summary(all_pairs[k], rng, args.resamples, k) for k in others}

    def row(name, k, s):
        ci, pci = s["auc_delta_ci95"], s["precision_delta_ci95"]
        return (f"| {name} | {k} | {s['sequences']} | {s['auc']['fp32']:.1f} | {s['auc'][k]:.1f} "
                f"| {s['auc_delta']:+.2f} [{ci[0]:+.2f}, {ci[1]:+.2f}] | {s['precision']['fp32']:.1f} "
                f"| {s['precision'][k]:.1f} | {s['precision_delta']:+.2f} [{pci[0]:+.2f}, {pci[1]:+.2f}] "
                f"| {s['auc_delta_median']:+.2f} | {s['flipped']['down']} / {s['flipped']['up']} |")

    print("| seed | run | seqs | AUC fp32 | AUC run | AUC run - fp32 [95% CI] | Prec fp32 | Prec run "
          "| Prec run - fp32 [95% CI] | median AUC delta | seqs down / up > 5 |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for k in others:
        for seed in seeds:
            print(row(str(seed), k, report["seeds"][str(seed)][k]))
        print(row("all", k, report["all"][k]))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
