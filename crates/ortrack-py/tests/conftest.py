"""Shared fixtures of the Python package's tests.

The parity tests compare against the CLI binary (``ORTRACK_CLI``, default
``target/release/ortrack``, which ``cargo test --release`` builds) on the
reference fixtures (``ORTRACK_FIXTURES``, default ``<repo>/../shared/fixtures``).
A missing one fails the tests that need it rather than skipping them.
"""

import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")  # got10k's report plots, no display

import numpy as np
import pytest
from PIL import Image

REPO = Path(__file__).resolve().parents[3]
INIT = [237.0, 191.0, 46.0, 31.0]


@pytest.fixture(scope="session")
def fixtures():
    p = Path(os.environ.get("ORTRACK_FIXTURES", REPO.parent / "shared" / "fixtures"))
    if not p.is_dir():
        pytest.fail(
            "reference fixtures not found at %s (set ORTRACK_FIXTURES)" % p, pytrace=False
        )
    return p


@pytest.fixture(scope="session")
def cli():
    p = Path(os.environ.get("ORTRACK_CLI", REPO / "target" / "release" / "ortrack"))
    if not p.is_file():
        pytest.fail(
            "the ortrack CLI was not found at %s (build it with cargo build --release, "
            "or set ORTRACK_CLI)" % p,
            pytrace=False,
        )
    return p


@pytest.fixture(scope="session")
def seq_dir(fixtures):
    return fixtures / "tracking" / "data_seq" / "UAV123" / "synth_public"


@pytest.fixture(scope="session")
def frames(seq_dir):
    """The fixture sequence as RGB uint8 arrays (PNG: lossless, as the CLI reads it)."""
    files = sorted(seq_dir.glob("*.png"))
    assert len(files) > 10, seq_dir
    return [np.asarray(Image.open(f).convert("RGB")) for f in files]


@pytest.fixture(scope="session")
def checkpoints(fixtures):
    c = fixtures / "checkpoints"
    return {
        "deit6": c / "ortrack_d_deit.pth.tar",
        "deit12": c / "ortrack_deit.pth.tar",
        "bundled": None,
    }


def run_cli(cli, *args):
    """Runs the CLI, failing with its stderr if it fails."""
    r = subprocess.run([str(cli), *map(str, args)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return r.stdout


def run_threads_in_child(script, *args, timeout=120):
    """Runs a threaded ``script`` in a child interpreter and returns its stdout,
    failing if it fails or does not finish in ``timeout`` seconds: a deadlock that
    holds the GIL would hang the test's own interpreter, timeouts included."""
    try:
        r = subprocess.run(
            [sys.executable, "-c", script, *map(str, args)],
            capture_output=True, text=True, timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        pytest.fail("deadlock: the threads did not finish in %d s" % timeout)
    assert r.returncode == 0, r.stderr
    return r.stdout


def read_boxes(path):
    """Parses a box file; Python's float() reads the CLI's shortest round-trip
    decimals back to the exact float64 values."""
    return [
        tuple(float(v) for v in line.split(","))
        for line in Path(path).read_text().splitlines()
    ]
