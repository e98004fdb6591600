"""``ortrack.analyze`` returns the document of ``ortrack analyze --json``, and
``ortrack.synth`` writes what ``ortrack synth`` writes (same summary, same
bytes)."""

import json

import ortrack
from conftest import run_cli


def test_analyze_is_the_cli_document(cli, fixtures):
    anno = fixtures / "tracking" / "anno" / "UAV123"
    r6 = fixtures / "tracking" / "results" / "deit6"
    r12 = fixtures / "tracking" / "results" / "deit12"
    for protocol in ["ortrack", "pytracking-uav", "got10k"]:
        want = json.loads(
            run_cli(
                cli, "analyze", "--anno", anno, "--results", r6, "--results",
                "%s=D-DeiT-12" % r12, "--protocol", protocol, "--json",
            )
        )
        got = ortrack.analyze([r6, "%s=D-DeiT-12" % r12], anno=anno, protocol=protocol)
        assert got == want
        assert set(got["trackers"]) == {"deit6", "D-DeiT-12"}
    # A dict names the trackers.
    by_dict = ortrack.analyze({"deit6": r6, "D-DeiT-12": r12}, anno=anno)
    assert by_dict == ortrack.analyze([r6, "%s=D-DeiT-12" % r12], anno=anno)


def test_synth_writes_what_the_cli_writes(cli, tmp_path):
    args = dict(preset="tiny", sequences=1, frames=6, seed=5, size="160x96")
    got = ortrack.synth(tmp_path / "py", **args)
    want = json.loads(
        run_cli(
            cli, "synth", "--out", tmp_path / "cli", "--preset", "tiny", "--sequences", "1",
            "--frames", "6", "--seed", "5", "--size", "160x96", "--json",
        )
    )
    assert got == want
    py_files = sorted(p.relative_to(tmp_path / "py") for p in (tmp_path / "py").rglob("*") if p.is_file())
    cli_files = sorted(p.relative_to(tmp_path / "cli") for p in (tmp_path / "cli").rglob("*") if p.is_file())
    assert py_files == cli_files and len(py_files) > 6
    for p in py_files:
        assert (tmp_path / "py" / p).read_bytes() == (tmp_path / "cli" / p).read_bytes(), p
