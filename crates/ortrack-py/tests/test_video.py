"""``ortrack.VideoReader`` decodes videos into the frames ``ortrack track --video``
tracks: tracking its frames in Python gives the CLI's boxes bit for bit (same
decoder, same library), on x264 main profile with B-frames and the moov atom at
the end, and on a file of ortrack's own writer; bad files raise errors naming
them."""

import shutil
from pathlib import Path

import numpy as np
import pytest

import ortrack
from conftest import REPO, read_boxes, run_cli, run_threads_in_child

VIDEOS = REPO / "crates" / "ortrack" / "tests" / "data" / "video"
INIT = [156.0, 89.0, 9.0, 14.0]  # the target in frame 0 (tests/data/video/README.md)


@pytest.mark.parametrize("name", ["main_bframes_moov_at_end.mp4", "ortrack_writer.mp4"])
def test_tracking_reader_frames_gives_the_cli_boxes(name, cli, tmp_path):
    video = VIDEOS / name
    out = tmp_path / "boxes.txt"
    init = ",".join("%r" % v for v in INIT)
    run_cli(cli, "track", "--video", video, "--init", init, "--output", out, "--threads", "1")
    want = read_boxes(out)

    reader = ortrack.VideoReader(video)
    assert reader.path == str(video)
    assert reader.frame_rate == pytest.approx(25.0)
    n = reader.frame_count
    tracker = ortrack.Tracker(threads=1)
    got, stamps = [], []
    for index, timestamp, frame in reader:
        assert index == len(got)
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        stamps.append(timestamp)
        if index == 0:
            tracker.initialize(frame, INIT)
            got.append(tuple(INIT))
        else:
            got.append(tracker.track(frame)[0])
    assert got == want
    assert len(got) == n
    assert stamps[0] == 0.0 and all(b > a for a, b in zip(stamps, stamps[1:]))
    # Exhausted: iteration stays at its end.
    assert next(iter(reader), None) is None


def test_bgr_frames_are_the_rgb_frames_reversed():
    video = VIDEOS / "baseline_faststart.mp4"
    rgb = [f for _, _, f in ortrack.VideoReader(video)]
    with ortrack.VideoReader(video, bgr=True) as reader:
        assert reader.bgr and "bgr=True" in repr(reader)
        bgr = [f for _, _, f in reader]
    assert len(rgb) == len(bgr) == 24
    for a, b in zip(rgb, bgr):
        np.testing.assert_array_equal(a, b[..., ::-1])
    # The frames are new arrays the caller owns.
    rgb[0][:] = 0
    assert ortrack.VideoReader(video).__next__()[2].any()


def test_y4m_and_frame_directories_read_too(tmp_path):
    frames = list(ortrack.VideoReader(VIDEOS / "full_95x63.y4m"))
    assert [i for i, _, _ in frames] == [0, 1, 2]
    assert frames[0][2].shape == (63, 95, 3)
    png = VIDEOS / "ffmpeg_png"
    d = tmp_path / "frames"
    d.mkdir()
    for i, f in enumerate(sorted(png.glob("baseline_faststart_*.png"))):
        shutil.copy(f, d / ("%06d.png" % (i + 1)))
    got = list(ortrack.VideoReader(d))
    assert len(got) == len(list(d.iterdir())) and got[0][1] is None


def test_bad_videos_raise_errors_naming_them(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere.mp4"):
        ortrack.VideoReader(tmp_path / "nowhere.mp4")
    with pytest.raises(ValueError, match=r"hevc\.mp4.*(HEVC|hevc|H\.265)"):
        ortrack.VideoReader(VIDEOS / "hevc.mp4")
    with pytest.raises(ValueError, match="no video track"):
        ortrack.VideoReader(VIDEOS / "audio_only.m4a")
    # Media cut short (moov first): the frames before the cut, then an error
    # naming the file and the frame.
    data = (VIDEOS / "baseline_faststart.mp4").read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) * 2 // 3])
    reader = ortrack.VideoReader(cut)
    frames = []
    with pytest.raises(ValueError, match=r"cut\.mp4.*frame (\d+)") as e:
        for item in reader:
            frames.append(item)
    assert 0 < len(frames) < 24
    assert ("frame %d" % len(frames)) in str(e.value)
    assert next(reader, None) is None  # a failed reader is closed


CLOSE_WHILE_READING = """
import sys, threading
import ortrack
reader = ortrack.VideoReader(sys.argv[1])
seen, started = [0], threading.Event()

def iterate():
    for _ in reader:
        seen[0] += 1
        started.set()

def close():
    started.wait()
    for _ in range(50):
        reader.close()

threads = [threading.Thread(target=f) for f in (iterate, close)]
for t in threads:
    t.start()
for t in threads:
    t.join()
assert seen[0] >= 1 and next(reader, None) is None
print(seen[0])
"""


def test_a_reader_closed_from_another_thread_ends_its_iteration():
    """``close`` from a second thread while the first decodes (with the GIL
    released and the reader's lock held) ends the iteration instead of
    deadlocking; the threads run in a child process with a time limit (a deadlock
    would hang the whole interpreter)."""
    video = VIDEOS / "baseline_faststart.mp4"
    assert int(run_threads_in_child(CLOSE_WHILE_READING, video)) >= 1
