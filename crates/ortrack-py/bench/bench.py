"""Benchmarks of the Python package (not a test: prints measurements).

1. Per-frame overhead of the Python call over the library: the wall time of
   ``Tracker.track`` seen from Python minus the library's own timing of the
   step (``last_timing["total"]``: crop, resize, normalisation, network,
   decoding), for RGB frames read in place and for BGR frames (packed into the
   tracker's buffer first).
2. Two-thread speed-up: two trackers (one engine thread each) on two
   sequences, one after the other and then in two Python threads.
3. How long a second Python thread waits for the GIL while one tracks.

    python crates/ortrack-py/bench/bench.py \
        --checkpoint ../shared/fixtures/checkpoints/ortrack_d_deit.pth.tar

Frames: the fixture sequence (``--frames-dir``, PNG), looped to ``--steps``.
"""

import argparse
import json
import os
import platform
import statistics
import threading
import time
from pathlib import Path

import numpy as np
from PIL import Image

import ortrack

REPO = Path(__file__).resolve().parents[3]
DEFAULT_FRAMES = REPO.parent / "shared/fixtures/tracking/data_seq/UAV123/synth_public"
INIT = [237.0, 191.0, 46.0, 31.0]


def run(tracker, frames, steps, convert=lambda f: f, intervals=None):
    """Tracks ``steps`` frames (the sequence looped, re-initialised at each
    pass); returns per-step (python wall, library total) seconds, and appends
    each step's (start, end) to ``intervals`` if given."""
    conv = [convert(f) for f in frames]
    out = []
    while len(out) < steps:
        tracker.initialize(conv[0], INIT)
        for f in conv[1:]:
            t0 = time.perf_counter()
            tracker.track(f)
            t1 = time.perf_counter()
            wall = t1 - t0
            if intervals is not None:
                intervals.append((t0, t1))
            out.append((wall, tracker.last_timing["total"]))
            if len(out) == steps:
                break
    return out


def overhead(args, frames, bgr):
    t = ortrack.Tracker(args.checkpoint, threads=1, bgr=bgr)
    conv = (lambda f: np.ascontiguousarray(f[..., ::-1])) if bgr else (lambda f: f)
    run(t, frames, 10, conv)  # warm up
    s = run(t, frames, args.steps, conv)
    walls = [w for w, _ in s]
    libs = [l for _, l in s]
    extra = [w - l for w, l in s]
    return {
        "frames": len(s),
        "python_ms_per_frame": 1e3 * statistics.mean(walls),
        "library_ms_per_frame": 1e3 * statistics.mean(libs),
        "overhead_us_per_frame_mean": 1e6 * statistics.mean(extra),
        "overhead_us_per_frame_median": 1e6 * statistics.median(extra),
        "overhead_percent_of_step": 100 * statistics.mean(extra) / statistics.mean(libs),
    }


def two_threads(args, frames):
    seqs = [frames, frames[::-1]]
    trackers = [ortrack.Tracker(args.checkpoint, threads=1) for _ in seqs]
    for t, s in zip(trackers, seqs):
        run(t, s, 5)  # warm up
    n = args.steps // 2

    # Best of `repeats` (wall seconds, process CPU seconds / wall seconds): a
    # CPU/wall ratio above 1 means the two steps did run at the same time.
    # `overlap`: the share of the threaded run during which both threads were
    # inside a step at once (0 if the GIL were held through a step).
    best_seq, best_par = (float("inf"), 0.0), (float("inf"), 0.0)
    overlap = 0.0
    for _ in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for t, s in zip(trackers, seqs):
            run(t, s, n)
        wall = time.perf_counter() - t0
        best_seq = min(best_seq, (wall, (time.process_time() - c0) / wall))

        spans = [[], []]
        threads = [
            threading.Thread(target=run, args=(t, s, n), kwargs={"intervals": spans[i]})
            for i, (t, s) in enumerate(zip(trackers, seqs))
        ]
        t0, c0 = time.perf_counter(), time.process_time()
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        wall = time.perf_counter() - t0
        best_par = min(best_par, (wall, (time.process_time() - c0) / wall))
        overlap = max(overlap, both_inside(*spans) / wall)
    return {
        "frames_per_tracker": n,
        "sequential_s": best_seq[0],
        "sequential_cpu_per_wall": best_seq[1],
        "two_threads_s": best_par[0],
        "two_threads_cpu_per_wall": best_par[1],
        "speedup": best_seq[0] / best_par[0],
        "both_threads_in_a_step_fraction": overlap,
    }


def both_inside(a, b):
    """Total length of the intersection of two sorted lists of disjoint intervals."""
    i = j = 0
    total = 0.0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        total += max(0.0, hi - lo)
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return total


def python_stalls(args, frames):
    """How long another Python thread is kept from running while one thread
    tracks: it sleeps 0.5 ms at a time and records the gaps between its
    wake-ups. With the GIL held through a step the longest gaps would be a
    whole step; released, they are the scheduler's."""
    t = ortrack.Tracker(args.checkpoint, threads=1)
    run(t, frames, 5)
    stop = threading.Event()
    stamps = []

    def ticker():
        while not stop.is_set():
            stamps.append(time.perf_counter())
            time.sleep(0.0005)

    th = threading.Thread(target=ticker)
    th.start()
    steps = run(t, frames, args.steps // 3)
    stop.set()
    th.join()
    gaps = sorted(b - a for a, b in zip(stamps, stamps[1:]))
    return {
        "step_ms_median": 1e3 * statistics.median(w for w, _ in steps),
        "other_thread_gap_ms_median": 1e3 * statistics.median(gaps),
        "other_thread_gap_ms_p99": 1e3 * gaps[int(0.99 * (len(gaps) - 1))],
        "other_thread_wakeups": len(stamps),
    }


def cpu_model():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", default=None, help="default: the bundled demo model")
    p.add_argument("--frames-dir", default=str(DEFAULT_FRAMES))
    p.add_argument("--steps", type=int, default=200, help="tracked frames per measurement")
    p.add_argument("--repeats", type=int, default=3, help="two-thread runs (best of)")
    args = p.parse_args()
    files = sorted(Path(args.frames_dir).glob("*.png"))
    if not files:
        raise SystemExit("no PNG frames in %s" % args.frames_dir)
    frames = [np.asarray(Image.open(f).convert("RGB")) for f in files]
    doc = {
        "host": cpu_model(),
        "load_average_1min": os.getloadavg()[0],
        "cpus": os.cpu_count(),
        "model": args.checkpoint or ortrack.BUNDLED_MODEL,
        "frame_size": list(frames[0].shape),
        "overhead_rgb": overhead(args, frames, bgr=False),
        "overhead_bgr": overhead(args, frames, bgr=True),
        "two_threads": two_threads(args, frames),
        "python_stalls": python_stalls(args, frames),
    }
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
