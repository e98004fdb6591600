#!/usr/bin/env python3
"""int8 against fp32 speed on a noisy host: the quietest of alternating runs.

    python3 bench/int8_speed.py [--models deit12,deit6,eva12,eva6] [--threads 1,2]
                                [--rounds 6] [--iters 10] [--ortrack BIN ...]

On a shared virtual machine the timings of one configuration move by tens of percent
between runs (other guests on the host), which medians of a few rounds do not remove.
This script alternates `ortrack bench --json` runs of fp32 and int8 (and of every binary
given, for an A/B of two builds) for `--rounds` rounds, and reports for each
configuration the smallest p10 forward time over the rounds: the speed when the host
was quietest, which is what the code can do. It prints int8 / fp32 per binary and
thread count, and fp32's peak fraction (2 x the network's MACs / that time / the
host's FMA peak; `--peak-gflops 1T,2T` to give the peak, else `ortrack bench --peak`
measures it once, taking its best of three).

Standard library only. The fixture checkpoints are read from `$ORTRACK_FIXTURES` or
../shared/fixtures.
"""

import argparse
import json
import os
import subprocess

from common import ROOT, ortrack_binary

FIXTURES = os.environ.get("ORTRACK_FIXTURES", str(ROOT.parent / "shared" / "fixtures"))
MODELS = {
    "deit12": "checkpoints/ortrack_deit.pth.tar",
    "deit6": "checkpoints/ortrack_d_deit.pth.tar",
    "eva12": "eva/checkpoints/ortrack_eva.pth.tar",
    "eva6": "eva/checkpoints/ortrack_d_eva.pth.tar",
}


def bench(bin_, ckpt, threads, precision, iters):
    """`ortrack bench --json` of one configuration."""
    cmd = [bin_, "bench", "--checkpoint", ckpt, "--threads", threads, "--precision", precision,
           "--iters", str(iters), "--warmup", "2", "--track-frames", "0", "--json"]
    out = subprocess.run([str(c) for c in cmd], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def peak(bin_, threads):
    """The host's fp32 FMA peak in GFLOP/s per thread count: the best of three runs."""
    best = {}
    for _ in range(3):
        for t in threads:
            out = subprocess.run([str(bin_), "bench", "--peak", "--threads", t, "--json"],
                                 check=True, capture_output=True, text=True).stdout
            j = json.loads(out)
            best[t] = max(best.get(t, 0.0), float(j["peak_gflops"]))
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", default="deit12,deit6,eva12,eva6")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--ortrack", action="append", help="binary (repeat for an A/B)")
    ap.add_argument("--peak-gflops", help="the host's FMA peak at each thread count, e.g. 103,206")
    args = ap.parse_args()
    bins = [ortrack_binary(b) for b in (args.ortrack or [None])]
    threads = args.threads.split(",")
    models = args.models.split(",")
    for m in models:
        if m not in MODELS:
            ap.error(f"--models: unknown model {m!r} (expected one of {', '.join(MODELS)})")
    if args.peak_gflops:
        vals = args.peak_gflops.split(",")
        if len(vals) != len(threads):
            ap.error(f"--peak-gflops: {len(vals)} values for {len(threads)} thread counts")
        gflops = dict(zip(threads, map(float, vals)))
    else:
        gflops = peak(bins[0], threads)
    best, macs = {}, {}
    for r in range(args.rounds):
        for m in models:
            ckpt = os.path.join(FIXTURES, MODELS[m])
            for t in threads:
                for p in ["fp32", "int8"]:
                    for b in bins:
                        j = bench(b, ckpt, t, p, args.iters)
                        key = (m, t, p, str(b))
                        best[key] = min(best.get(key, float("inf")), j["forward_ms"]["p10"])
                        macs[m] = j["macs"]
        print(f"round {r + 1}/{args.rounds} done", flush=True)
    print(f"\nsmallest p10 over {args.rounds} alternating rounds, ms per forward pass; "
          f"peak {', '.join(f'{v:.0f} GFLOP/s at {t} thread(s)' for t, v in gflops.items())}\n")
    print("| binary | model | threads | fp32 ms (peak fraction) | int8 ms | int8 / fp32 |")
    print("| --- | --- | --- | --- | --- | --- |")
    for b in bins:
        for m in models:
            for t in threads:
                f, i = best[(m, t, "fp32", str(b))], best[(m, t, "int8", str(b))]
                frac = 2 * macs[m] / (f * 1e-3) / (gflops[t] * 1e9)
                print(f"| {b} | {m} | {t} | {f:.1f} ({frac:.2f}) | {i:.1f} | {i / f:.2f} |")


if __name__ == "__main__":
    main()
