"""The Python tracker reproduces ``ortrack track`` bit for bit on the fixture
sequence, for both fixture checkpoints and the bundled model (exact float64
equality: both run the same library code on the same pixels), and gives the
same boxes whatever the frame's memory layout."""

import json
import threading

import numpy as np
import pytest

import ortrack
from conftest import INIT, read_boxes, run_cli, run_threads_in_child


def python_boxes(tracker, frames, convert=lambda f: f):
    tracker.initialize(convert(frames[0]), INIT)
    boxes = [tuple(INIT)]
    for f in frames[1:]:
        box, score = tracker.track(convert(f))
        assert 0.0 < score < 1.0
        boxes.append(box)
    return boxes


@pytest.mark.parametrize(
    "model, precision",
    [("deit6", "fp32"), ("deit12", "fp32"), ("bundled", "fp32"), ("deit6", "int8"), ("bundled", "int8")],
)
def test_boxes_match_the_cli_bit_for_bit(model, precision, checkpoints, cli, seq_dir, frames, tmp_path):
    ckpt = checkpoints[model]
    out = tmp_path / "boxes.txt"
    args = ["track", "--frames", seq_dir, "--init", ",".join("%r" % v for v in INIT)]
    args += ["--output", out, "--threads", "1", "--precision", precision]
    if ckpt is not None:
        args += ["--checkpoint", ckpt]
    run_cli(cli, *args)
    want = read_boxes(out)
    assert len(want) == len(frames)

    tracker = ortrack.Tracker(ckpt, threads=1, precision=precision)
    assert tracker.precision == precision
    got = python_boxes(tracker, frames)
    assert got == want
    if ckpt is None:
        assert tracker.model == ortrack.BUNDLED_MODEL
        assert tracker.params["hold_below"] > 0  # the bundled model's guards are on
    else:
        assert tracker.params["hold_below"] == 0  # a checkpoint: the reference tracker


def test_layouts_give_the_same_boxes(frames):
    """BGR, strided, sliced and Fortran-ordered frames are read as the RGB frame."""
    n = 8
    want = python_boxes(ortrack.Tracker(), frames[:n])

    bgr = python_boxes(ortrack.Tracker(bgr=True), frames[:n], lambda f: f[..., ::-1].copy())
    assert bgr == want
    # A BGR view with a negative channel stride, read with bgr=True.
    rgb_view = python_boxes(ortrack.Tracker(bgr=True), frames[:n], lambda f: f[..., ::-1])
    assert rgb_view == want
    # An RGB view with a negative channel stride (packed into a buffer).
    flipped = python_boxes(ortrack.Tracker(), frames[:n], lambda f: f[..., ::-1].copy()[..., ::-1])
    assert flipped == want

    def embedded(f):
        # The frame as a slice of a larger canvas: packed rows, row stride > 3 W.
        h, w, _ = f.shape
        canvas = np.zeros((h + 7, w + 13, 3), np.uint8)
        canvas[3 : 3 + h, 5 : 5 + w] = f
        view = canvas[3 : 3 + h, 5 : 5 + w]
        assert not view.flags.c_contiguous
        return view

    assert python_boxes(ortrack.Tracker(), frames[:n], embedded) == want
    assert python_boxes(ortrack.Tracker(), frames[:n], np.asfortranarray) == want
    # Rows at a negative stride (a vertically flipped view of a flipped copy).
    upside_down = lambda f: np.ascontiguousarray(f[::-1])[::-1]  # noqa: E731
    assert python_boxes(ortrack.Tracker(), frames[:n], upside_down) == want

    def read_only(f):
        g = f.copy()
        g.setflags(write=False)
        return g

    assert python_boxes(ortrack.Tracker(), frames[:n], read_only) == want


def test_two_threads_track_two_sequences_like_one(frames):
    """Two trackers in two Python threads (the GIL released during each step)
    give the boxes each gives alone."""
    n = 10
    seqs = [frames[:n], frames[n : 2 * n]]
    alone = [python_boxes(ortrack.Tracker(), s) for s in seqs]
    got = [None, None]

    def run(i):
        got[i] = python_boxes(ortrack.Tracker(), seqs[i])

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert got == alone


SHARED_TRACKER = """
import json, sys, threading
import numpy as np
from PIL import Image
import ortrack
files = sorted(__import__("pathlib").Path(sys.argv[1]).glob("*.png"))[:12]
frames = [np.asarray(Image.open(f).convert("RGB")) for f in files]
init = json.loads(sys.argv[2])
tracker = ortrack.Tracker()
boxes, reads, done = [], [0], threading.Event()

def track():
    tracker.initialize(frames[0], init)
    boxes.extend(tracker.track(f)[0] for f in frames[1:])
    done.set()

def read():
    while not done.is_set():
        tracker.state
        tracker.last_timing
        reads[0] += 1

threads = [threading.Thread(target=f) for f in (track, read)]
for t in threads:
    t.start()
for t in threads:
    t.join()
print(json.dumps({"boxes": boxes, "reads": reads[0]}))
"""


def test_a_shared_tracker_is_read_from_another_thread_while_it_tracks(frames, seq_dir):
    """One thread tracks while another reads the tracker's state and timing. The
    step holds the tracker's lock while it re-takes the GIL, so a reader that waited
    for that lock with the GIL held would deadlock with it (and hang the whole
    interpreter): the threads run in a child process with a time limit. The boxes
    are those of the tracker alone."""
    n = 12
    want = python_boxes(ortrack.Tracker(), frames[:n])[1:]
    got = json.loads(run_threads_in_child(SHARED_TRACKER, seq_dir, json.dumps(list(INIT))))
    assert [tuple(b) for b in got["boxes"]] == want
    assert got["reads"] > 0
