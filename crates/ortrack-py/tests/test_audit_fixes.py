"""Regression tests of an audit's findings: input the native module must refuse
with a Python exception (never abort), Ctrl-C during ``synth``, and messages in
the Python API's own terms."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

import ortrack
import ortrack.got10k
import ortrack.pytracking

BOX = [20.0, 20.0, 16.0, 12.0]


def frame(h=64, w=80):
    return np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def tracker():
    return ortrack.Tracker()


# ---- 1. a huge frame that cannot be read in place ----


@pytest.mark.parametrize("method", ["initialize", "track"])
def test_huge_broadcast_frame_is_a_memory_error(tracker, method):
    huge = np.broadcast_to(np.uint8(0), (2**30, 2**31, 3))  # a view, no memory
    tracker.initialize(frame(), BOX)
    args = (huge, BOX) if method == "initialize" else (huge,)
    with pytest.raises(MemoryError) as e:
        getattr(tracker, method)(*args)
    msg = str(e.value)
    assert "%dx%d" % (2**31, 2**30) in msg, msg
    assert str(3 * 2**31 * 2**30) in msg, msg
    # Still usable.
    tracker.initialize(frame(), BOX)
    tracker.track(frame())


# ---- 2. Ctrl-C during synth ----

_SIGINT_CHILD = r"""
import sys, ortrack
out, again = sys.argv[1], sys.argv[2]
try:
    ortrack.synth(out, sequences=50, frames=2000, size="1280x720")
except KeyboardInterrupt:
    print("KeyboardInterrupt", flush=True)
    # The stop was for that call only: the next one runs.
    ortrack.synth(again, sequences=1, frames=2)
    print("next call ok", flush=True)
    raise
"""


def test_sigint_stops_synth_with_keyboard_interrupt(tmp_path):
    out = tmp_path / "big"
    p = subprocess.Popen(
        [sys.executable, "-c", _SIGINT_CHILD, str(out), str(tmp_path / "again")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.monotonic() + 8
        while not any(out.rglob("*.jpg")) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert any(out.rglob("*.jpg")), "synth wrote no frame in 8 s"
        time.sleep(0.3)
        sent = time.monotonic()
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=5)
        took = time.monotonic() - sent
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert "KeyboardInterrupt" in stdout, stderr
    assert "next call ok" in stdout, stderr
    assert "KeyboardInterrupt" in stderr  # re-raised, so the child exits on it
    assert p.returncode != 0
    assert took < 5
    # The frames written are whole.
    jpgs = sorted(out.rglob("*.jpg"))
    assert jpgs
    for j in jpgs:
        with Image.open(j) as im:
            im.load()


# ---- 3. an empty output path ----


def test_synth_refuses_an_empty_path(tmp_path, monkeypatch):
    (tmp_path / "precious.txt").write_text("keep")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match="output folder path is empty"):
        ortrack.synth("", sequences=1, frames=2)
    with pytest.raises(ValueError, match="output folder path is empty"):
        ortrack.synth("", sequences=1, frames=2, force=True)
    assert sorted(os.listdir(tmp_path)) == ["precious.txt"]


# ---- 4. force=True ----


def test_synth_force_clears_the_folder(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "stale.txt").write_text("old")
    with pytest.raises(ValueError) as e:
        ortrack.synth(out, sequences=1, frames=2)
    assert "force=True" in str(e.value) and "--force" not in str(e.value)
    assert (out / "stale.txt").exists()
    summary = ortrack.synth(out, sequences=1, frames=2, force=True)
    assert summary["sequences"][0]["frames"] == 2
    assert not (out / "stale.txt").exists()
    assert len(list(out.rglob("*.jpg"))) == 2


# ---- 5. boxes ----


@pytest.mark.parametrize(
    "box, exc, words",
    [
        (b"abcd", TypeError, "bytes"),
        (bytearray(b"abcd"), TypeError, "bytearray"),
        ([True, True, True, True], TypeError, "box[0] is a bool"),
        ([10, 10, 20, False], TypeError, "box[3] is a bool"),
        (np.array([True] * 4), TypeError, "box[0] is a bool"),
        (["10", "10", "20", "20"], TypeError, "box[0] must be a number, got str"),
        ([10, None, 20, 20], TypeError, "box[1] must be a number, got NoneType"),
        ([10**400, 0, 10, 10], ValueError, "box[0] (int) is too large for a float"),
    ],
)
def test_boxes_that_are_not_numbers(tracker, box, exc, words):
    with pytest.raises(exc) as e:
        tracker.initialize(frame(), box)
    assert words in str(e.value)
    assert "got list" not in str(e.value)


def test_got10k_adapter_passes_the_box_through():
    g = ortrack.got10k.Tracker()
    with pytest.raises(TypeError, match="str"):
        g.init(frame(), "1234")
    g.init(frame(), np.array(BOX))
    assert g.tracker.state == tuple(BOX)


# ---- 6. pytracking precision ----


def test_pytracking_adapter_takes_precision():
    assert ortrack.pytracking.Tracker(SimpleNamespace(precision="int8")).tracker.precision == "int8"
    assert ortrack.pytracking.Tracker(precision="int8").tracker.precision == "int8"
    assert ortrack.pytracking.Tracker().tracker.precision == "fp32"


# ---- 7. analyze ----


@pytest.fixture
def results_with_equals(tmp_path):
    (tmp_path / "anno").mkdir()
    (tmp_path / "run=1").mkdir()
    for d in ("anno", "run=1"):
        (tmp_path / d / "s.txt").write_text("10,10,20,20\n" * 5)
    return tmp_path


def test_analyze_does_not_split_paths(results_with_equals):
    b = results_with_equals
    # A pathlib.Path is a folder, never DIR=NAME.
    assert list(ortrack.analyze(b / "run=1", anno=b / "anno")["trackers"]) == ["run=1"]
    # So is a str naming an existing folder.
    assert list(ortrack.analyze(str(b / "run=1"), anno=b / "anno")["trackers"]) == ["run=1"]
    # Otherwise a str is DIR=NAME.
    got = ortrack.analyze("%s=mine" % (b / "run=1"), anno=b / "anno")
    assert list(got["trackers"]) == ["mine"]


def test_analyze_messages_and_refusals(results_with_equals):
    b = results_with_equals
    with pytest.raises(ValueError) as e:
        ortrack.analyze([], anno=b / "anno")
    assert "--" not in str(e.value) and "results" in str(e.value)
    with pytest.raises(ValueError, match="root="):
        ortrack.analyze(b / "run=1", anno=b / "anno", root=b)
    with pytest.raises(ValueError, match="bogus") as e:
        ortrack.analyze(b / "run=1", anno=b / "anno", attributes=["bogus"])
    assert "no attributes" in str(e.value)


def test_analyze_refuses_unknown_attributes(tmp_path):
    root = tmp_path / "synth"
    ortrack.synth(root, sequences=2, frames=4, occlusion="none", out_of_view=False)
    res = tmp_path / "res"
    res.mkdir()
    for gt in (root / "anno" / "UAV123").glob("*.txt"):
        (res / gt.name).write_text(gt.read_text())
    kw = dict(benchmark="synth", root=root)
    known = ortrack.analyze(res, attributes="all", **kw)["attributes"]
    assert known, "the synthetic sequences carry attributes"
    with pytest.raises(ValueError) as e:
        ortrack.analyze(res, attributes=["bogus"], **kw)
    msg = str(e.value)
    assert "bogus" in msg and all(a in msg for a in known), msg
    one = next(iter(known))
    assert list(ortrack.analyze(res, attributes=[one], **kw)["attributes"]) == [one]


# ---- 8. messages ----


@pytest.mark.parametrize(
    "dtype, hint",
    [
        (np.uint16, "(frame >> 8).astype(numpy.uint8)"),
        (np.float32, "(frame * 255).round().astype(numpy.uint8)"),
        (np.float64, "(frame * 255).round().astype(numpy.uint8)"),
        (np.int64, "numpy.clip(frame, 0, 255).astype(numpy.uint8)"),
    ],
)
def test_dtype_hints(tracker, dtype, hint):
    with pytest.raises(TypeError) as e:
        tracker.initialize(frame().astype(dtype), BOX)
    assert hint in str(e.value)
    if dtype == np.uint16:
        assert "* 255" not in str(e.value)


@pytest.mark.parametrize(
    "kwargs, exc, words",
    [
        ({"quality": 256}, ValueError, "quality must be in 1..=100, got 256"),
        ({"quality": 0}, ValueError, "quality must be in 1..=100, got 0"),
        ({"sequences": -1}, ValueError, "sequences must be in 1..=100000, got -1"),
        ({"frames": 10**30}, ValueError, "frames must be in 1..=100000"),
        ({"seed": -5}, ValueError, "seed must be in 0..=18446744073709551615, got -5"),
        ({"seed": 2**64}, ValueError, "seed must be in 0..="),
        ({"quality": 9.5}, TypeError, "quality must be an int"),
        ({"sequences": True}, TypeError, "sequences must be an int"),
    ],
)
def test_synth_integer_arguments(tmp_path, kwargs, exc, words):
    with pytest.raises(exc) as e:
        ortrack.synth(tmp_path / "o", **kwargs)
    assert words in str(e.value)
    assert not (tmp_path / "o").exists()
