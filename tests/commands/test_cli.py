"""The command line: exit codes, refusals, help and messages."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from usd_layered_ground.cli import build_parser, main
from tests.conftest import ROOT

FAST = ["--cell-size", "0.1", "--layer-count", "3", "--tile-size", "8", "-qq"]


def _run(*args):
    return subprocess.run([sys.executable, "-m", "usd_layered_ground.cli", *map(str, args)],
                          capture_output=True, text=True)


def test_bake_succeeds_and_prints_progress_to_stderr(sample, tmp_path):
    inp = sample("ball_drop")
    res = _run("bake", inp, tmp_path / "o.usdc", "--cell-size", "0.1", "--layer-count", "3")
    assert res.returncode == 0, res.stderr
    assert res.stdout == "" and "wrote" in res.stderr
    # stderr is no terminal here: progress lines in a stable format, never a carriage return
    assert "\r" not in res.stderr
    lines = res.stderr.splitlines()
    assert lines[-2].startswith("usdlayer: progress: frame 36/36 (100%), ") and " frames/s, ETA " in lines[-2]
    assert all(line.startswith("usdlayer: ") for line in lines), res.stderr
    assert (tmp_path / "o.usdc").exists() and not (tmp_path / "o.partial.usdc").exists()


def test_quiet_bake_says_only_its_summary_and_qq_nothing(sample, tmp_path):
    flags = [f for f in FAST if f != "-qq"]
    res = _run("bake", sample("ball_drop"), tmp_path / "o.usdc", *flags, "-q")
    assert res.returncode == 0 and res.stderr.startswith("usdlayer: wrote @"), res.stderr
    assert len(res.stderr.splitlines()) == 1
    res = _run("bake", sample("ball_drop"), tmp_path / "o.usdc", *flags, "-qq", "--overwrite")
    assert res.returncode == 0 and res.stderr == ""


@pytest.mark.parametrize("case", ["same", "exists", "nodir", "suffix"])
def test_refusals_exit_2_and_touch_nothing(sample, tmp_path, case):
    inp = sample("ball_drop")
    before = inp.read_bytes()
    out = {"same": inp, "exists": tmp_path / "o.usda", "nodir": tmp_path / "missing" / "o.usda",
           "suffix": tmp_path / "o.abc"}[case]
    if case == "exists":
        out.write_text("keep me")
    res = _run("bake", inp, out, *FAST)
    assert res.returncode == 2, res.stderr
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
    assert inp.read_bytes() == before
    if case == "exists":
        assert out.read_text() == "keep me" and "--overwrite" in res.stderr
    assert not list(tmp_path.glob("*.partial.*"))


def test_overwrite_replaces(sample, tmp_path):
    out = tmp_path / "o.usda"
    out.write_text("old")
    assert main(["bake", str(sample("ball_drop")), str(out), "--overwrite", *FAST]) == 0
    assert out.read_text().startswith("#usda")


def test_missing_input_exit_1_names_path(tmp_path):
    res = _run("bake", tmp_path / "nope.usda", tmp_path / "o.usda")
    assert res.returncode == 1 and "nope.usda" in res.stderr and "Traceback" not in res.stderr


def test_garbage_input_cannot_open(tmp_path):
    bad = tmp_path / "bad.usda"
    bad.write_text("this is not usd\n")
    res = _run("bake", bad, tmp_path / "o.usda")
    assert res.returncode == 1 and "cannot open" in res.stderr and res.stderr.count("\n") == 1


def test_bad_parameter_exit_2_before_any_file(sample, tmp_path):
    res = _run("bake", sample("ball_drop"), tmp_path / "o.usda", "--layer-count", "0")
    assert res.returncode == 2 and "layerCount" in res.stderr
    res = _run("bake", sample("ball_drop"), tmp_path / "o.usda", "--preset", "clay")
    assert res.returncode == 2 and "mud" in res.stderr and "snow" in res.stderr
    assert not list(tmp_path.glob("o*"))


def test_usage_errors_exit_2(tmp_path):
    assert _run().returncode == 2
    res = _run("bake", "a.usda", "b.usda", "--frames", "x")
    assert res.returncode == 2 and "--frames" in res.stderr


def test_ambiguous_ground_lists_candidates(tmp_path):
    from samples import authoring as A
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), start=1, end=3)
    A.add_ground(st, "/World/GroundA", size=(1, 1))
    A.add_ground(st, "/World/GroundB", size=(1, 1), center=(3, 0))
    A.add_sphere(st, "/World/Ball", 0.1, [(1, (0, 0, 0.2)), (3, (0, 0, 0))])
    st.Save()
    res = _run("bake", inp, tmp_path / "o.usda")
    assert res.returncode == 1
    assert "</World/GroundA>" in res.stderr and "</World/GroundB>" in res.stderr
    res = _run("bake", inp, tmp_path / "o.usda", "--ground", "/World/GroundB", *FAST)
    assert res.returncode == 0, res.stderr


def test_help_describes_every_flag():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():
        for action in p._actions:
            if action.option_strings and action.dest != "help":
                assert action.help, f"usdlayer {name} {action.option_strings} has no help"
    text = sub.choices["bake"].format_help()
    for word in ("--ground", "--collider", "--frames", "--preset", "--params", "--layer-count",
                 "--layer-spacing", "--cell-size", "--tile-size", "--overwrite", "examples:", "layeredGround:ringHeights"):
        assert word in text


def test_report_gives_the_mass_balance_per_frame(sample, tmp_path):
    import json
    rep = tmp_path / "r.json"
    assert main(["bake", str(sample("ball_drop")), str(tmp_path / "o.usdc"), "--report", str(rep), *FAST]) == 0
    data = json.loads(rep.read_text())
    assert data["schema_version"] == 4
    assert data["units"] == {"meters_per_unit": 1.0, "length": "m", "volume": "m³"}
    frames = data["frames"]
    assert len(frames) == 36 == data["totals"]["frames"]
    carved = sum(f["carved_volume_new"] for f in frames)
    assert carved == pytest.approx(data["totals"]["carved_volume"]) and carved > 0
    g = data["grid"]
    faces = sum(f["carved_faces_new"] for f in frames)
    assert faces == data["totals"]["carved_faces"] == frames[-1]["carved_faces_total"]
    assert carved == pytest.approx(faces * g["du"] * g["dv"] * g["spacing"])
    # _total keys are running totals of the _new ones, frame by frame
    assert [f["carved_faces_total"] for f in frames] == list(np.cumsum([f["carved_faces_new"] for f in frames]))
    np.testing.assert_allclose([f["carved_volume_total"] for f in frames],
                               np.cumsum([f["carved_volume_new"] for f in frames]))
    assert frames[-1]["displaced_volume_total"] == pytest.approx(data["totals"]["displaced_volume"])


@pytest.mark.parametrize("case", ["input", "out", "partial", "nodir", "usd"])
def test_a_report_path_that_would_clobber_or_fail_is_refused_before_any_work(sample, tmp_path, case):
    inp = sample("ball_drop")
    before = inp.read_bytes()
    out = tmp_path / "o.usdc"
    other = tmp_path / "other_bake.usdc"  # --report given another bake's name by mistake
    other.write_bytes(b"another bake")
    report = {"input": inp, "out": out, "partial": tmp_path / "o.partial.usdc",
              "nodir": tmp_path / "missing" / "r.json", "usd": other}[case]
    res = _run("bake", inp, out, *FAST, "--report", report)
    assert res.returncode == 2, res.stderr
    assert res.stderr.count("\n") == 1 and res.stderr.startswith(f"usdlayer: error: --report @{report}@")
    assert inp.read_bytes() == before and not out.exists() and not (tmp_path / "o.partial.usdc").exists()
    assert other.read_bytes() == b"another bake"


def test_a_cell_larger_than_the_ground_is_refused(sample, tmp_path):
    res = _run("bake", sample("ball_drop"), tmp_path / "o.usdc", "--cell-size", "3m", "-qq")
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res.stderr
    assert "flag --cell-size = 3 is larger than the ground's 2 x 2 rectangle" in res.stderr
    assert not (tmp_path / "o.usdc").exists()


def test_a_cell_that_does_not_divide_the_ground_warns_and_spacing_follows_the_cell_used(tmp_path):
    """--cell-size 30 on a 100 cm ground: 3 faces of 33.33 cm, layers 33.33 cm apart (auto spacing)."""
    import usd_layered_ground as lg
    from samples import authoring as A

    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), up="Z", meters_per_unit=0.01, start=1, end=3)
    A.add_ground(st, "/World/Ground", size=(100.0, 100.0))
    A.add_sphere(st, "/World/Ball", 20.0, [(1, (0.0, 0.0, 30.0)), (3, (0.0, 0.0, 0.0))])
    st.Save()
    with pytest.warns(UserWarning, match=r"keyword cell_size = 30 does not divide the 100 x 100 rectangle: "
                                         r"its 3 x 3 faces are 33\.3333 x 33\.3333"):
        got = lg.read_input(inp, cell_size=30, layer_count=3)
    assert got.grid.du == pytest.approx(100 / 3) and got.grid.spacing == got.grid.du == got.params.layer_spacing
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a cell that divides the ground gives no warning
        assert lg.read_input(inp, cell_size=25, layer_count=3).grid.spacing == 25.0


def test_frames_wholly_outside_the_stage_are_refused_unless_insisted_on(sample, tmp_path):
    inp = sample("ball_drop")  # frames 1:36
    res = _run("bake", inp, tmp_path / "o.usdc", *FAST, "--frames", "100:200")
    assert res.returncode == 2 and res.stderr.count("\n") == 1
    assert "--frames 100:200 lies wholly outside the stage's 1:36" in res.stderr and "--frames-outside" in res.stderr
    assert not (tmp_path / "o.usdc").exists()
    res = _run("bake", inp, tmp_path / "o.usdc", *FAST, "--frames", "100:102", "--frames-outside")
    assert res.returncode == 0, res.stderr


def test_fractional_frames_say_which_whole_timecodes_they_bake(sample, tmp_path):
    res = _run("bake", sample("ball_drop"), tmp_path / "o.usdc", *FAST, "--frames", "1.5:3")
    assert res.returncode == 0
    assert "usdlayer: warning: --frames 1.5:3 bakes whole timecodes only: 2:3" in res.stderr


def test_the_api_refuses_a_malformed_frame_range_with_its_own_error(sample, tmp_path):
    import usd_layered_ground as lg
    from usd_layered_ground.errors import UsageError

    with pytest.raises(UsageError, match="frames = 'x': give"):
        lg.read_input(sample("ball_drop"), frames="x")
    assert lg.read_input(sample("ball_drop"), frames="2:4").frames == [2.0, 3.0, 4.0]


def test_smaller_argument_checks(sample, tmp_path):
    """No abbreviated flag; --progress-every > 0; diff names a file that is no bake."""
    inp = sample("ball_drop")
    res = _run("bake", inp, tmp_path / "o.usdc", "--layer", "3", "-qq")
    assert res.returncode == 2 and "unrecognized arguments: --layer" in res.stderr
    res = _run("bake", inp, tmp_path / "o.usdc", "--progress-every", "0", "-qq")
    assert res.returncode == 2 and "expected a number of seconds > 0" in res.stderr
    assert _run("bake", inp, tmp_path / "o.usdc", *FAST).returncode == 0
    res = _run("diff", tmp_path / "o.usdc", inp)
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "is not a usdlayer bake" in res.stderr


def test_help_and_docs_name_region_files_as_they_are_written(capsys):
    """The stem, then .regionKofN, then the suffix: out.region2of4.usdc for out.usdc."""

    from usd_layered_ground.baking.plan import region_path
    from usd_layered_ground.baking.report import region_report_path

    region = region_path("out.usdc", 2, 4)
    assert region.name == "out.region2of4.usdc"
    first = region_path("out.usdc", 1, 4)
    helps = {}
    for cmd in ("bake", "merge"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        helps[cmd] = " ".join(capsys.readouterr().out.split())
    assert "OUT.regionKofN" not in helps["bake"] + helps["merge"]
    assert f"({region.name} for out.usdc)" in helps["bake"], helps["bake"]
    assert f"{first.name}, ... for out.usdc" in helps["merge"], helps["merge"]
    assert region_report_path(first).name in helps["merge"], helps["merge"]
    root = ROOT
    for doc in (root / "README.md", root / "docs" / "regions.md"):
        text = doc.read_text()
        assert "OUT.regionKofN" not in text and "OUT.region1ofN" not in text, doc
    assert f"`{region.name}` for `out.usdc`" in (root / "docs" / "regions.md").read_text()
    assert f"`{region_report_path(region).name}`" in (root / "docs" / "regions.md").read_text()


def test_a_frame_range_that_starts_below_zero_is_the_flag_s_value(sample, tmp_path, capsys):
    """argparse alone reads --frames -5:30 as a flag and says 'expected one argument'."""
    for cmd in (["bake", "in.usda", "out.usdc"], ["init", "in.usda", "out.usda"], ["maps", "b.usdc", "-o", "d"]):
        for text, want in (("-5:30", (-5.0, 30.0)), ("-2.5:-1", (-2.5, -1.0)), ("1:3", (1.0, 3.0))):
            assert build_parser().parse_args([*cmd, "--frames", text]).frames == want, (cmd, text)
            assert build_parser().parse_args([*cmd, f"--frames={text}"]).frames == want, (cmd, text)
    out = tmp_path / "o.usdc"
    assert main(["bake", str(sample("ball_drop")), str(out), *FAST]) == 0
    capsys.readouterr()
    assert main(["maps", str(out), "-o", str(tmp_path / "m"), "--frames", "-5:1"]) == 2
    err = capsys.readouterr().err
    assert "--frames -5:1 is outside the baked range" in err and "expected one argument" not in err, err


def test_a_signal_while_the_command_starts_ends_it_with_nothing_written(tmp_path):
    """The entry point's first handler ends the process at once (its modules may be half
    loaded, USD would swallow a KeyboardInterrupt and go on)."""
    import subprocess
    import sys

    code = ("import os, signal, usd_layered_ground.launch as L; signal.signal(signal.SIGINT, L._starting); "
            "os.kill(os.getpid(), signal.SIGINT); print('went on')")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 130 and res.stdout == ""
    assert res.stderr == "usdlayer: stopped by SIGINT while starting; nothing was read or written\n"


def test_a_signal_swallowed_before_the_frame_loop_still_stops_the_bake():
    """A stop signal whose Interrupted something caught (USD's plugin loading prints it and
    goes on) is kept, and raised again before the bake starts."""
    import signal

    from usd_layered_ground.cli import StopSignals
    from usd_layered_ground.errors import Interrupted

    stops = StopSignals()
    stops.check()  # nothing pending
    try:
        stops._handle(signal.SIGTERM, None)
    except Interrupted:
        pass  # swallowed, as USD would
    with pytest.raises(Interrupted) as got:
        stops.check()
    assert got.value.exit_code == 143
