#!/usr/bin/env python3
"""int8 against fp32 on the synthetic occlusion benchmark, with paired intervals.

    python3 bench/int8_accuracy.py [--seeds 5,6,7,4242] [--work DIR] [--checkpoint CKPT]

Generates the bench preset at each seed (`ortrack synth --preset bench`), tracks it
with `ortrack eval` at `--precision fp32` and `--precision int8` (the bundled demo
model and its guards unless `--checkpoint` is given), scores both with
`ortrack analyze --json --per-sequence`, and prints, per seed and over all seeds:
AUC and Prec@20 of each precision, the mean paired per-sequence difference
(int8 - fp32) with its 95% percentile bootstrap interval over sequences, the median
per-sequence difference, and how many sequences moved by more than 5 AUC points
(the tracker kept the target in one run and lost it in the other). `--json PATH`
also writes the numbers. Finished evaluations in `--work` are reused.

Standard library only. `--ortrack` names the binary (default: target/release/ortrack,
built with `cargo build --release` if missing).
"""

import argparse
import json
import random
import statistics
import subprocess
from pathlib import Path

from common import ROOT, bootstrap_ci, ortrack_binary, sh

PRECISIONS = ["fp32", "int8"]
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


def summary(pairs, rng, resamples):
    """pairs: [(fp32 (auc, prec), int8 (auc, prec))] over sequences."""
    d_auc = [b[0] - a[0] for a, b in pairs]
    d_prec = [b[1] - a[1] for a, b in pairs]
    return {
        "sequences": len(pairs),
        "auc": {p: statistics.fmean(x[i][0] for x in pairs) for i, p in enumerate(PRECISIONS)},
        "precision": {p: statistics.fmean(x[i][1] for x in pairs) for i, p in enumerate(PRECISIONS)},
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
    ap.add_argument("--json", help="also write the numbers here")
    args = ap.parse_args()
    bin_ = ortrack_binary(args.ortrack)
    work = Path(args.work)
    seeds = [int(s) for s in args.seeds.split(",")]
    rng = random.Random(0)
    all_pairs, report = [], {"checkpoint": args.checkpoint or "bundled demo model", "seeds": {}}
    for seed in seeds:
        data = work / f"bench_{seed}"
        if not (data / "synth.json").exists():
            sh([bin_, "synth", "--preset", "bench", "--seed", seed, "--out", data, "--force"],
               stdout=subprocess.DEVNULL)
        results = {}
        for p in PRECISIONS:
            out = work / "results" / p / f"bench_{seed}"
            cmd = [bin_, "eval", "--benchmark", "synth", "--root", data, "--output", out, "--precision", p]
            if args.checkpoint:
                cmd += ["--checkpoint", args.checkpoint]
            sh(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            results[p] = out
        seq = per_sequence(bin_, data, results)
        pairs = [(seq["fp32"][s], seq["int8"][s]) for s in sorted(seq["fp32"])]
        all_pairs += pairs
        report["seeds"][str(seed)] = summary(pairs, rng, args.resamples)
    report["all"] = summary(all_pairs, rng, args.resamples)

    def row(name, s):
        ci, pci = s["auc_delta_ci95"], s["precision_delta_ci95"]
        return (f"| {name} | {s['sequences']} | {s['auc']['fp32']:.1f} | {s['auc']['int8']:.1f} "
                f"| {s['auc_delta']:+.2f} [{ci[0]:+.2f}, {ci[1]:+.2f}] | {s['precision']['fp32']:.1f} "
                f"| {s['precision']['int8']:.1f} | {s['precision_delta']:+.2f} [{pci[0]:+.2f}, {pci[1]:+.2f}] "
                f"| {s['auc_delta_median']:+.2f} | {s['flipped']['down']} / {s['flipped']['up']} |")

    print("| seed | seqs | AUC fp32 | AUC int8 | AUC int8 - fp32 [95% CI] | Prec fp32 | Prec int8 "
          "| Prec int8 - fp32 [95% CI] | median AUC delta | seqs down / up > 5 |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for seed in seeds:
        print(row(str(seed), report["seeds"][str(seed)]))
    print(row("all", report["all"]))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
