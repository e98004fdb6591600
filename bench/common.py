"""Helpers shared by the scripts of bench/: running the ortrack binary, bootstrap
intervals. Standard library only."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def sh(cmd, **kw):
    """Runs `cmd` (echoed on stderr); raises on a non-zero exit."""
    print("[bench] " + " ".join(str(c) for c in cmd), file=sys.stderr, flush=True)
    return subprocess.run([str(c) for c in cmd], check=True, **kw)


def ortrack_binary(path):
    """`path`, or target/release/ortrack (built with `cargo build --release` if missing)."""
    if path:
        return Path(path)
    b = ROOT / "target/release/ortrack"
    if not b.exists():
        sh(["cargo", "build", "--release"], cwd=ROOT)
    return b


def mean(xs):
    return sum(xs) / len(xs)


def bootstrap_ci(values, resamples, rng):
    """95% percentile interval of the mean over resampled sequences."""
    n = len(values)
    means = sorted(mean([values[rng.randrange(n)] for _ in range(n)]) for _ in range(resamples))
    return [means[int(0.025 * resamples)], means[int(0.975 * resamples) - 1]]
