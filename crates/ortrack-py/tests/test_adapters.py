"""The adapters run through their toolkits' own code paths.

got10k: the toolkit is installed; its ``ExperimentGOT10k`` runs and reports the
adapter on a synthetic GOT-10k ``val`` folder written by ``ortrack.synth``.

pytracking / OSTrack: not on PyPI, so the driver below follows their documented
tracker interface (``pytracking/evaluation/tracker.py``: the tracker class is
built from a parameter object, gets ``visdom``; ``initialize(image, init_info)``
with ``init_info["init_bbox"]``; ``track(image, info)`` with
``info["previous_output"]``; ``out["target_bbox"]`` collected per frame; and
``run_video``'s form, ``{"init_bbox": {1: box}}`` then ``track(frame)``).
"""

import json
import os
from collections import OrderedDict
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

import ortrack
import ortrack.pytracking


@pytest.fixture(scope="module")
def got10k_root(tmp_path_factory):
    """A one-sequence GOT-10k val subset: 12 synthetic frames, target always seen."""
    root = tmp_path_factory.mktemp("got10k")
    summary = ortrack.synth(
        root, layout="got10k", sequences=1, frames=12, seed=3, size="320x192",
        occlusion="none", out_of_view=False,
    )
    assert summary["sequences"][0]["absent_frames"] == 0
    os.rename(root / "train", root / "val")
    for name in (root / "val" / "list.txt").read_text().split():
        seq = root / "val" / name
        n = len((seq / "groundtruth.txt").read_text().splitlines())
        # The toolkit's val meta also reads this label; the synthetic frames never cut the target.
        (seq / "cut_by_image.label").write_text("0\n" * n)
    return root


def test_got10k_experiment_runs_and_reports_the_adapter(got10k_root, tmp_path):
    from got10k.experiments import ExperimentGOT10k
    from got10k.trackers import Tracker as Got10kTracker

    import ortrack.got10k

    tracker = ortrack.got10k.Tracker(name="ORTrack-demo")
    assert isinstance(tracker, Got10kTracker)
    e = ExperimentGOT10k(
        str(got10k_root), subset="val", result_dir=str(tmp_path / "results"),
        report_dir=str(tmp_path / "reports"),
    )
    e.run(tracker)
    perf = e.report([tracker.name])
    assert set(perf) == {"ORTrack-demo"}
    assert 0.0 <= perf["ORTrack-demo"]["overall"]["ao"] <= 1.0

    # The recorded boxes are the tracker's own on the toolkit's (PIL) frames.
    img_files, anno = e.dataset[0][:2]  # report() turned return_meta on
    name = e.dataset.seq_names[0]
    rec = tmp_path / "results" / "GOT-10k" / "ORTrack-demo" / name / ("%s_001.txt" % name)
    recorded = np.loadtxt(rec, delimiter=",")
    direct = ortrack.Tracker()
    direct.initialize(np.asarray(Image.open(img_files[0]).convert("RGB")), anno[0])
    for f, row in zip(img_files[1:], recorded[1:]):
        box, _ = direct.track(np.asarray(Image.open(f).convert("RGB")))
        np.testing.assert_allclose(row, box, rtol=0, atol=1e-3)  # the record file keeps 3 decimals
    assert json.loads((tmp_path / "reports" / "GOT-10k" / "ORTrack-demo" / "performance.json").read_text())


def pytracking_run_sequence(tracker_class, params, frames, init_bbox):
    """pytracking's ``Tracker.run_sequence`` / ``_track_sequence`` as documented."""
    tracker = tracker_class(params)
    tracker.visdom = None
    init_info = {"init_bbox": init_bbox}
    output = {"target_bbox": [], "time": []}
    out = tracker.initialize(frames[0], init_info)
    if out is None:
        out = {}
    prev_output = OrderedDict(out)
    output["target_bbox"].append(out.get("target_bbox", init_info.get("init_bbox")))
    assert tracker.params.visualization is False
    for frame_num, image in enumerate(frames[1:], start=1):
        info = {"previous_output": prev_output}
        out = tracker.track(image, info)
        prev_output = OrderedDict(out)
        output["target_bbox"].append(out["target_bbox"])
    return output


def test_pytracking_style_tracker(frames):
    seq = frames[:8]
    init = [237.0, 191.0, 46.0, 31.0]
    params = SimpleNamespace(threads=1, debug=0)  # a pytracking parameter object
    out = pytracking_run_sequence(ortrack.pytracking.Tracker, params, seq, init)
    assert len(out["target_bbox"]) == len(seq)

    direct = ortrack.Tracker(threads=1)
    direct.initialize(seq[0], init)
    want = [init] + [list(direct.track(f)[0]) for f in seq[1:]]
    assert out["target_bbox"] == want

    # run_video's multi-object form: {"init_bbox": {1: box}}, then track(frame).
    t = ortrack.pytracking.Tracker(checkpoint=None)
    first = t.initialize(seq[0], {"init_bbox": OrderedDict({1: init})})
    assert first["target_bbox"] == {1: init}
    assert t.track(seq[1])["target_bbox"][1] == want[1]

    with pytest.raises(ValueError, match="init_bbox"):
        t.initialize(seq[0], {"bbox": init})
    with pytest.raises(TypeError, match="unknown option"):
        ortrack.pytracking.Tracker(cuda=True)
