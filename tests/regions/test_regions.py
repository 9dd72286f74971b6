"""Region bakes (``--region K/N``, ``merge``, ``--workers``): a shot split into
regions, baked apart and merged, is identical to the bake of the whole
(``diff --rtol 0 --atol 0``), whatever the split; region tasks resume like
any bake; bad or missing region files are refused in one line."""

from __future__ import annotations

import shutil
import signal

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

from samples import authoring as A
from usd_layered_ground.baking import plan as regions
from usd_layered_ground.regions import merge as region_merge
from usd_layered_ground.baking.baker import Baker, BakeRequest
from usd_layered_ground.cli import main
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.errors import Interrupted
from usd_layered_ground.params import ParamSources

from ..helpers import cli, one_error_line

GRID = {"cell_size": 0.05, "layer_count": 4, "tile_size": 8}


def crowd(path):
    """Four balls far apart at the corners, and two crossing near each other in the middle."""
    st = A.new_stage(str(path), up="Z", start=1, end=16)
    A.add_ground(st, "/World/Ground", size=(8.0, 8.0))
    for i, (x, y) in enumerate([(-3.2, -3.2), (3.0, -3.2), (-3.2, 3.0), (3.0, 3.0)]):
        A.add_sphere(st, f"/World/Ball{i}", 0.25, [(1, (x, y, 0.6)), (8, (x + 0.2, y, -0.1)),
                                                   (16, (x + 0.6, y + 0.1, -0.1))])
    A.add_sphere(st, "/World/PairA", 0.2, [(1, (-0.4, 0.0, 0.5)), (16, (0.4, 0.0, -0.1))])
    A.add_sphere(st, "/World/PairB", 0.2, [(1, (0.4, 0.3, 0.5)), (16, (-0.3, 0.1, -0.1))])
    st.Save()
    return path


def req(inp, out, region=None, **kw):
    return BakeRequest(str(inp), str(out), ParamSources(above=[("test", {**GRID, **kw})]), overwrite=True,
                       region=region)


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    d = tmp_path_factory.mktemp("regions")
    inp = crowd(d / "crowd.usda")
    Baker(req(inp, d / "serial.usdc")).run()
    return d, inp


def _same(a, b):
    d = diff_files(str(a), str(b), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


@pytest.mark.parametrize("n", [1, 2, 5])
def test_regions_merged_are_the_serial_bake(shot, tmp_path, n, monkeypatch):
    d, inp = shot
    out = d / f"split{n}.usdc"
    if n == 5:  # a save after every region: the path a merge of large region files takes
        from usd_layered_ground.regions import files as regions_io

        monkeypatch.setattr(regions_io, "MERGE_SAVE_BYTES", 1)
    baked = []
    for k in range(1, n + 1):
        b = Baker(req(inp, regions.region_path(out, k, n), region=(k, n)))
        baked += [c.path for c in b.colliders]
        b.run()
    assert sorted(baked) == sorted(f"/World/{p}" for p in ("Ball0", "Ball1", "Ball2", "Ball3", "PairA",
                                                           "PairB"))  # each collider in one region
    used = region_merge.merge(out)
    _same(d / "serial.usdc", out)
    assert [p for p in used if Sdf.Layer.Find(str(p))] == []  # no region layer is left open


def test_colliders_invisible_at_some_frames_split_like_the_rest(shot, tmp_path):
    """Ball1 is hidden at frames 4 to 10 by its own visibility, a fifth ball at 1 to 6
    by its rig's: the split still merges to the serial bake, and the plan gives
    those frames no reach (Ball1 costs less than when it is seen throughout)."""
    d, seen = shot
    inp = crowd(tmp_path / "crowd.usda")
    st = Usd.Stage.Open(str(inp))
    vis = UsdGeom.Imageable(st.GetPrimAtPath("/World/Ball1")).CreateVisibilityAttr()
    vis.Set("invisible", 4)
    vis.Set("inherited", 11)
    vis = UsdGeom.Xform.Define(st, "/World/Rig").CreateVisibilityAttr()
    vis.Set("invisible", 1)
    vis.Set("inherited", 7)
    A.add_sphere(st, "/World/Rig/Ball4", 0.25, [(1, (0.0, -3.0, 0.3)), (16, (0.5, -2.6, -0.1))])
    st.Save()
    Baker(req(inp, tmp_path / "serial.usdc")).run()
    for n in (2, 3):
        out = tmp_path / f"split{n}.usdc"
        for k in range(1, n + 1):
            b = Baker(req(inp, regions.region_path(out, k, n), region=(k, n)))
            b.run()
        region_merge.merge(out)
        _same(tmp_path / "serial.usdc", out)
    cost = {g.colliders[0]: g.cost for g in b.plan.groups if len(g.colliders) == 1}
    before = {g.colliders[0]: g.cost for g in Baker(req(seen, d / "p.region1of2.usdc", region=(1, 2))).plan.groups
              if len(g.colliders) == 1}
    assert 0 < cost["/World/Ball1"] < before["/World/Ball1"], (cost, before)


def test_the_plan_keeps_colliders_that_meet_together_and_balances_the_rest(shot):
    d, inp = shot
    b = Baker(req(inp, d / "plan.region1of3.usdc", region=(1, 3)))
    groups = [g.colliders for g in b.plan.groups]
    assert ["/World/PairA", "/World/PairB"] in groups  # they carve near each other
    assert sum(len(g) for g in groups) == 6 and len(groups) == 5
    assert all(b.plan.colliders(k) for k in (1, 2, 3))
    # every task computes the same split
    again = Baker(req(inp, d / "plan.region2of3.usdc", region=(2, 3))).plan
    assert again.fingerprint == b.plan.fingerprint and again.region_of == b.plan.region_of


def test_a_stopped_region_resumes_and_the_merge_is_still_the_serial_bake(shot, tmp_path):
    d, inp = shot
    out = tmp_path / "out.usdc"
    shutil.copy(inp, tmp_path / inp.name)
    inp = tmp_path / inp.name
    Baker(req(inp, d / "ref.usdc")).run() if not (d / "ref.usdc").exists() else None
    for k in (1, 2):
        rp = regions.region_path(out, k, 2)
        b = Baker(req(inp, rp, region=(k, 2), save_every=3))
        if k == 2:
            b2 = b

            def stop(done, total, t):
                if done == 7:
                    b2.request_stop(signal.SIGTERM)

            with pytest.raises(Interrupted):
                b.run(stop)
            b = Baker(req(inp, rp, region=(k, 2), save_every=3))
            report = b.run()
            assert report.resumed_at == 7
        else:
            report = b.run()
        from usd_layered_ground.baking.report import write_region_report

        write_region_report(b, report)  # as the CLI's region task does
    # A merged report would lack region 2's frames before its resume: OUT is merged all the
    # same, the report refused in one line that says so (exit 2), and the region files stay.
    code, err = cli("merge", out, "--report", tmp_path / "r.json", "--keep")
    assert code == 2, err
    line = one_error_line(err)
    assert line.startswith(f"usdlayer: error: wrote @{out}@, but not the report @{tmp_path / 'r.json'}@: ") and \
        "covers region 2's frames from frame 8 on only" in line and "--restart" in line, line
    assert not (tmp_path / "r.json").exists()
    ref = tmp_path / "ref" / "serial.usdc"
    ref.parent.mkdir()
    shutil.copy(inp, ref.parent / inp.name)
    Baker(req(ref.parent / inp.name, ref, save_every=3)).run()
    _same(ref, out)
    region_merge.merge(out, overwrite=True)  # and without --report, as before
    _same(ref, out)


def test_merge_refuses_missing_mismatched_and_stale_regions(shot, tmp_path):
    d, inp = shot
    shutil.copy(inp, tmp_path / inp.name)
    inp = tmp_path / inp.name
    out = tmp_path / "out.usdc"
    Baker(req(inp, regions.region_path(out, 1, 2), region=(1, 2))).run()
    code, err = cli("merge", out)
    assert code == 2 and "out.region2of2.usdc" in one_error_line(err) and "missing" in err
    Baker(req(inp, regions.region_path(out, 2, 2), region=(2, 2), layer_count=3)).run()  # another bake
    code, err = cli("merge", out)
    assert code == 2 and "another split or another bake" in one_error_line(err)
    Baker(req(inp, regions.region_path(out, 2, 2), region=(2, 2))).run()
    stage = Usd.Stage.Open(str(inp))  # the input changes: a ball grows
    stage.GetPrimAtPath("/World/Ball0").GetAttribute("radius").Set(0.3)
    stage.Save()
    code, err = cli("merge", out)
    assert code == 2 and "stale" in one_error_line(err)
    assert not out.exists()


def test_sand_conserve_mode_splits_like_the_rest(shot, tmp_path):
    """Conserve mode balances each collider on its own, so sand splits too."""
    d, inp = shot
    shutil.copy(inp, tmp_path / inp.name)
    inp = tmp_path / inp.name
    Baker(req(inp, tmp_path / "serial.usdc", preset="sand")).run()
    out = tmp_path / "out.usdc"
    for k in (1, 2, 3):
        Baker(req(inp, regions.region_path(out, k, 3), region=(k, 3), preset="sand")).run()
    region_merge.merge(out)
    _same(tmp_path / "serial.usdc", out)


def test_a_region_task_run_again_keeps_its_finished_region_file(shot, tmp_path, capsys):
    """A farm's retry of a task that completed: the region file of this very task is kept
    (exit 0, the file untouched); one of other parameters is refused as any existing OUT."""
    d, inp = shot
    out = tmp_path / "out.usdc"
    flags = ["--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8"]
    assert main(["bake", str(inp), str(out), "--region", "1/2", *flags, "-qq"]) == 0
    region = regions.region_path(out, 1, 2)
    before = (region.stat().st_mtime_ns, region.read_bytes())
    capsys.readouterr()
    assert main(["bake", str(inp), str(out), "--region", "1/2", *flags]) == 0
    assert "usdlayer: region 1/2 is baked already: @" in capsys.readouterr().err
    assert (region.stat().st_mtime_ns, region.read_bytes()) == before
    assert main(["bake", str(inp), str(out), "--region", "1/2", "--cell-size", "0.05", "--layer-count", "5",
                 "--tile-size", "8"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "exists; pass --overwrite" in line, line
    assert (region.stat().st_mtime_ns, region.read_bytes()) == before


def test_region_flags_from_the_command_line(shot, tmp_path):
    d, inp = shot
    shutil.copy(inp, tmp_path / inp.name)
    inp = tmp_path / inp.name
    out = tmp_path / "out.usdc"
    flags = ["--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8", "-qq"]
    for k in (1, 2):
        assert main(["bake", str(inp), str(out), "--region", f"{k}/2", *flags]) == 0
    assert main(["merge", str(out), "-q"]) == 0
    assert not regions.region_path(out, 1, 2).exists()  # merged, then removed
    _same(d / "serial.usdc", out)
    with pytest.raises(SystemExit) as exit_:
        main(["bake", str(inp), str(tmp_path / "x.usdc"), "--region", "3/2"])
    assert exit_.value.code == 2


def test_a_local_dask_cluster_bakes_the_serial_result(shot, tmp_path):
    pytest.importorskip("dask.distributed")
    d, inp = shot
    shutil.copy(inp, tmp_path / inp.name)
    out = tmp_path / "out.usdc"
    assert main(["bake", str(tmp_path / inp.name), str(out), "--workers", "2", "--regions", "3",
                 "--report", str(tmp_path / "r.json"), "--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8",
                 "-qq"]) == 0
    _same(d / "serial.usdc", out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["crowd.usda", "out.usdc", "r.json"]
    import json

    got = json.loads((tmp_path / "r.json").read_text())
    serial = Baker(req(tmp_path / inp.name, tmp_path / "s.usdc")).run()
    assert got["totals"]["carved_faces"] == serial.carved_faces > 0
    assert [f["carved_faces_new"] for f in got["frames"]] == [f.carved_faces_new for f in serial.frames]
    assert got["colliders"] == serial.colliders


def test_ctrl_c_to_a_local_dask_bake_stops_it_in_one_line(shot, tmp_path):
    """A Ctrl-C reaches the terminal's whole process group. The local cluster's workers
    start with it ignored, so the client alone stops, and stops the cluster: no worker
    traceback, no cluster log, one line saying what is kept."""
    pytest.importorskip("dask.distributed")
    import os
    import subprocess
    import sys

    d, inp = shot
    shutil.copy(inp, tmp_path / inp.name)
    proc = subprocess.Popen([sys.executable, "-m", "usd_layered_ground", "bake", str(tmp_path / inp.name),
                             str(tmp_path / "out.usdc"), "--workers", "1", "--regions", "6", "--cell-size", "0.02",
                             "--layer-count", "4", "--tile-size", "8"], stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    lines = []
    for line in proc.stderr:  # until the first region is done: the others are still to bake
        lines.append(line)
        if "region" in line and "done" in line:
            break
    os.killpg(proc.pid, signal.SIGINT)
    lines += proc.stderr.readlines()
    assert proc.wait(60) == 130, "".join(lines)
    err = "".join(lines)
    assert "Traceback" not in err and "distributed." not in err and "KeyboardInterrupt" not in err, err
    assert lines[-1].startswith("usdlayer: stopped by SIGINT with ") and \
        " of 6 regions finished; what the region tasks saved beside @" in lines[-1], err
    assert lines[0].startswith("usdlayer: ground </World/Ground>: ") and lines[0].rstrip("\n").endswith("6 regions on a local Dask cluster of 1 worker"), err
    assert not (tmp_path / "out.usdc").exists()
    # The first stop reached the tasks: the running one saved a checkpoint, the finished ones
    # stay, no task was killed holding its lock; the same command again keeps and continues them.
    left = sorted(p.name for p in tmp_path.iterdir())
    assert not [p for p in left if p.endswith(".lock") or ".stop-" in p], left
    finished = [p for p in left if p.startswith("out.region") and p.endswith("of6.usdc")]
    assert finished and any(p.endswith(".partial.usdc") for p in left), left
    again = subprocess.run([sys.executable, "-m", "usd_layered_ground", "bake", str(tmp_path / inp.name),
                            str(tmp_path / "out.usdc"), "--workers", "1", "--regions", "6", "--cell-size", "0.02",
                            "--layer-count", "4", "--tile-size", "8"], capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert again.stderr.count("kept (baked already)") == len(finished), again.stderr
    assert "continuing the partial bake" in again.stderr, again.stderr
    Baker(req(tmp_path / inp.name, tmp_path / "serial.usdc", cell_size=0.02)).run()
    _same(tmp_path / "serial.usdc", tmp_path / "out.usdc")


def test_a_stop_while_the_cluster_starts_says_nothing_was_baked(shot, tmp_path, monkeypatch):
    """A Ctrl-C before any region task is given out (the local cluster still starting):
    one line saying this run baked nothing, not that the region tasks kept their work."""
    distributed = pytest.importorskip("dask.distributed")

    def starting(*args, **kwargs):  # the signal arrives as the cluster's workers start
        raise Interrupted("stopped by SIGINT", signum=signal.SIGINT)

    monkeypatch.setattr(distributed, "LocalCluster", starting)
    d, inp = shot
    code, err = cli("bake", inp, tmp_path / "out.usdc", "--workers", "1", "--cell-size", "0.05", "--layer-count", "4",
                    "--tile-size", "8", "-q")
    assert code == 130, err
    assert one_error_line(err) == (f"usdlayer: stopped by SIGINT, before any region began: this run baked "
                                   f"nothing (what earlier runs left beside @{tmp_path / 'out.usdc'}@ stays)"), err
    assert list(tmp_path.iterdir()) == []


def test_a_region_tasks_warnings_reach_the_client_once_each_in_its_words(tmp_path, capfd):
    """A Dask worker's own stderr would print a task's warnings raw (with their source line),
    once per worker: the client gives each once, as the CLI gives any warning."""
    pytest.importorskip("dask.distributed")
    st = A.new_stage(str(tmp_path / "shot.usda"), up="Z", start=1, end=4)
    A.add_ground(st, "/World/Ground", size=(4.0, 4.0))
    A.add_sphere(st, "/World/Ball", 0.25, [(1, (-1.2, 0.0, 0.5)), (4, (-1.0, 0.0, -0.1))])
    A.add_sphere(st, "/World/High", 0.25, [(1, (1.2, 0.0, 3.0)), (4, (1.0, 0.0, 3.0))])
    st.Save()
    assert main(["bake", str(tmp_path / "shot.usda"), str(tmp_path / "out.usdc"), "--workers", "2",
                 "--regions", "2", "--cell-size", "0.3", "--layer-count", "3", "--tile-size", "8", "-q"]) == 0
    err = capfd.readouterr().err
    lines = [ln for ln in err.splitlines() if "never touched the ground" in ln]
    assert len(lines) == 1 and lines[0].startswith("usdlayer: warning: collider </World/High>"), err
    # a warning of the read, which the client and every task give: once too
    assert len([ln for ln in err.splitlines() if "does not divide" in ln]) == 1, err
    assert "UserWarning" not in err and "warnings.warn" not in err, err
    assert "PXR_WORK_THREAD_LIMIT" not in err and "####" not in err, err  # USD's own banner for it, silenced


def test_any_split_of_any_crowd_merges_to_the_serial_bake(tmp_path_factory):
    """Hypothesis picks which balls take part, where, and the region count."""
    from hypothesis import given, settings, strategies as st

    @settings(max_examples=6, deadline=None)
    @given(st.lists(st.tuples(st.floats(-3.4, 3.2), st.floats(-3.4, 3.2)), min_size=1, max_size=5),
           st.integers(1, 6))
    def check(spots, n):
        d = tmp_path_factory.mktemp("split")
        stage = A.new_stage(str(d / "shot.usda"), up="Z", start=1, end=8)
        A.add_ground(stage, "/World/Ground", size=(8.0, 8.0))
        for i, (x, y) in enumerate(spots):
            A.add_sphere(stage, f"/World/B{i}", 0.25, [(1, (x, y, 0.5)), (8, (x + 0.3, y, -0.1))])
        stage.Save()
        Baker(req(d / "shot.usda", d / "serial.usdc")).run()
        out = d / "out.usdc"
        for k in range(1, n + 1):
            Baker(req(d / "shot.usda", regions.region_path(out, k, n), region=(k, n))).run()
        region_merge.merge(out)
        _same(d / "serial.usdc", out)

    check()


def test_a_region_tasks_error_crosses_to_the_dask_client_whole():
    import pickle

    from usd_layered_ground.errors import ColliderFrameError, Interrupted, WriteError

    e = pickle.loads(pickle.dumps(ColliderFrameError("bad point", path="/World/B0", time=3.5)))
    assert (type(e), str(e), e.path, e.time) == (ColliderFrameError, "bad point", "/World/B0", 3.5)
    assert pickle.loads(pickle.dumps(Interrupted("stop", signum=15))).exit_code == 143
    assert pickle.loads(pickle.dumps(WriteError("disk", kept=True))).kept is True


def test_a_region_bake_allocates_its_window_of_the_ground_only(shot, tmp_path):
    """Each region's state covers the rectangle of its tiles, far less than the
    ground for balls at the corners, and still holds every tile it writes."""
    d, inp = shot
    from usd_layered_ground.baking.memory import memory_estimate

    whole = Baker(req(inp, tmp_path / "whole.usdc"))
    assert whole.state.grid == whole.grid and whole.state.opacity.shape == (4, 160, 160)
    sizes = []
    for k in range(1, 6):
        b = Baker(req(inp, regions.region_path(tmp_path / "o.usdc", k, 5), region=(k, 5)))
        w = b.state.grid
        r0, c0 = w.tile_origin
        for r, c in b.plan.tiles(k):
            assert r0 <= r < r0 + w.tiles_v and c0 <= c < c0 + w.tiles_u
        assert b.state.opacity.shape == (4, w.nv, w.nu)
        assert memory_estimate(b.grid, 96, w) < memory_estimate(b.grid, 96)
        sizes.append(w.nu * w.nv)
    assert max(sizes) <= 0.3 * 160 * 160, sizes  # the corner balls' regions are small


def test_a_bumpy_mesh_ground_splits_like_a_flat_one(tmp_path):
    """Rest heights and normals of a window are the whole ground's there: a
    mesh ground's heights are sampled vertex by vertex, its normals with the
    vertices around the window."""
    st = A.new_stage(str(tmp_path / "bumpy.usda"), up="Z", start=1, end=10)
    A.add_ground(st, "/World/Ground", size=(8.0, 8.0), divisions=24,
                 heights=lambda x, y: 0.15 * np.sin(1.3 * x) * np.cos(0.9 * y))
    for i, (x, y) in enumerate([(-3.0, -3.0), (2.9, -2.8), (0.2, 3.0)]):
        A.add_sphere(st, f"/World/B{i}", 0.3, [(1, (x, y, 0.6)), (10, (x + 0.5, y, -0.05))])
    st.Save()
    inp = tmp_path / "bumpy.usda"
    Baker(req(inp, tmp_path / "serial.usdc", rest_surface="mesh", rest_mesh="/World/Ground")).run()
    out = tmp_path / "out.usdc"
    for k in (1, 2, 3):
        b = Baker(req(inp, regions.region_path(out, k, 3), region=(k, 3), rest_surface="mesh",
                      rest_mesh="/World/Ground"))
        assert b.state.grid.nu * b.state.grid.nv < b.grid.nu * b.grid.nv
        b.run()
    region_merge.merge(out)
    _same(tmp_path / "serial.usdc", out)


def test_a_ground_too_large_for_memory_names_the_region_count_that_fits(shot, tmp_path, monkeypatch):
    from usd_layered_ground.baking import memory

    d, inp = shot
    grid = Baker(req(inp, tmp_path / "a.usdc")).grid
    windows = [Baker(req(inp, regions.region_path(tmp_path / "w.usdc", k, 5), region=(k, 5))).window
               for k in range(1, 6)]
    need = memory.memory_estimate(grid, 96)
    fixed = memory.memory_estimate(grid, 96, grid.window(0, 0, 0, 0))
    sizes = sorted(memory.memory_estimate(grid, 96, w) for w in windows)
    have = (sizes[0] + sizes[-1]) // 2  # the smallest region fits, the largest does not
    n = -(-(need - fixed) // (have - fixed))
    monkeypatch.setattr(memory, "available_memory", lambda: have / memory.MEMORY_FRACTION)
    flags = ["--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8", "-qq"]
    code, err = cli("bake", inp, tmp_path / "o.usdc", *flags)
    assert code == 2 and f"bake it in regions (--region K/N, --workers), about {n} or more" in one_error_line(err)
    # each region bakes when its window fits, and is refused naming itself when not
    verdicts = []
    for k, w in enumerate(windows, 1):
        fits = memory.memory_estimate(grid, 96, w) <= int(have)
        code, err = cli("bake", inp, tmp_path / "o.usdc", "--region", f"{k}/5", *flags)
        assert code == (0 if fits else 2), err
        if not fits:
            assert f"region {k}/5 ({w.nu} x {w.nv} faces)" in one_error_line(err)
        verdicts.append(fits)
    assert True in verdicts and False in verdicts  # both cases are seen


def test_the_merged_report_is_the_serial_report(shot, tmp_path):
    """Counts and per-collider entries equal; volumes equal but for float64 rounding;
    a resumed region's report, which lacks frames, is refused."""
    import json

    d, inp = shot
    shutil.copy(inp, tmp_path / inp.name)
    inp = tmp_path / inp.name
    flags = ["--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8", "-qq"]
    assert main(["bake", str(inp), str(tmp_path / "serial.usdc"), "--report", str(tmp_path / "serial.json"),
                 *flags]) == 0
    out = tmp_path / "out.usdc"
    for k in (1, 2, 3):
        assert main(["bake", str(inp), str(out), "--region", f"{k}/3", *flags]) == 0
    assert main(["merge", str(out), "--report", str(tmp_path / "merged.json"), "-q"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["crowd.usda", "merged.json", "out.usdc", "serial.json",
                                                          "serial.usdc"]
    a, b = (json.loads((tmp_path / f).read_text()) for f in ("serial.json", "merged.json"))
    assert b["output"] == str(out)
    for key in ("seconds", "output"):
        a.pop(key), b.pop(key)

    def split(x, vols):
        """x without its displaced volumes, which go to ``vols``."""
        if isinstance(x, dict):
            vols += [v for k, v in x.items() if k == "displaced_volume_total"]
            return {k: split(v, vols) for k, v in x.items() if k != "displaced_volume_total"}
        if isinstance(x, list):
            return [split(v, vols) for v in x]
        return x

    va, vb = [], []
    sa, sb = split(a, va), split(b, vb)
    sa["totals"].pop("displaced_volume"), sb["totals"].pop("displaced_volume")
    assert sa == sb  # every count, case, sub-step and carved volume exactly
    assert len(va) == len(vb) == 16 and np.allclose(va, vb, rtol=1e-12, atol=0)
    assert a["frames"][-1]["carved_faces_total"] > 0 and max(va) > 0

    # a region stopped and resumed reports its frames from the resume only: refused
    rp = regions.region_path(out, 2, 3)
    b2 = Baker(req(inp, rp, region=(2, 3), save_every=3))
    with pytest.raises(Interrupted):
        b2.run(lambda done, total, t: done == 7 and b2.request_stop(signal.SIGTERM))
    from usd_layered_ground.baking.report import write_region_report

    for k in (1, 3):  # of the same settings as region 2's (save_every)
        b = Baker(req(inp, regions.region_path(out, k, 3), region=(k, 3), save_every=3))
        write_region_report(b, b.run())
    again = Baker(req(inp, rp, region=(2, 3), save_every=3))
    write_region_report(again, again.run())
    code, err = cli("merge", out, "--report", tmp_path / "m2.json", "--overwrite")
    line = one_error_line(err)
    assert code == 2 and "out.region2of3.usdc.report.json" in line and "resumed" in line, line
    assert line.startswith(f"usdlayer: error: wrote @{out}@, but not the report"), line  # OUT is whole
    assert not (tmp_path / "m2.json").exists() and regions.region_path(out, 2, 3).exists()


@pytest.mark.parametrize("extra", [{}, {"preset": "sand"}])
def test_a_large_grounds_bake_holds_only_what_its_colliders_reach(shot, tmp_path, monkeypatch, extra):
    """On a ground past LARGE_GROUND_CELLS the serial bake's state covers the
    rectangle of tiles its colliders reach (a one-region plan), and the bake is
    the very bake of the whole ground's state."""
    st = A.new_stage(str(tmp_path / "corner.usda"), up="Z", start=1, end=12)
    A.add_ground(st, "/World/Ground", size=(8.0, 8.0))
    A.add_sphere(st, "/World/B0", 0.25, [(1, (-2.5, -2.0, 0.5)), (12, (-1.8, -2.0, -0.05))])
    A.add_sphere(st, "/World/B1", 0.2, [(1, (-1.0, -2.8, 0.5)), (12, (-1.2, -2.2, 0.0))])
    st.Save()
    inp = tmp_path / "corner.usda"
    Baker(req(inp, tmp_path / "whole.usdc", **extra)).run()
    monkeypatch.setattr(regions, "LARGE_GROUND_CELLS", 1)
    b = Baker(req(inp, tmp_path / "reach.usdc", **extra))
    w = b.state.grid
    assert w.nu * w.nv < 0.4 * b.grid.nu * b.grid.nv and b.state.opacity.shape == (4, w.nv, w.nu)
    b.run()
    _same(tmp_path / "whole.usdc", tmp_path / "reach.usdc")


def test_a_merge_imports_none_of_the_bakes_kernels(shot, tmp_path):
    """``usdlayer merge`` copies samples: SciPy's ndimage (a quarter second to import) is
    the bake's, and a farm's merge task should not pay for it. Checked after a whole merge."""
    import subprocess
    import sys

    d, inp = shot
    out = tmp_path / "out.usdc"
    for k in (1, 2):
        Baker(req(inp, regions.region_path(out, k, 2), region=(k, 2))).run()
    code = ("import sys; from usd_layered_ground.cli import main; rc = main(['merge', sys.argv[1], '-qq']); "
            "print(rc, sorted(m for m in sys.modules if m.startswith(('scipy', 'usd_layered_ground.baking.baker', "
            "'usd_layered_ground.core.rules', 'usd_layered_ground.baking.checkpoint'))))")
    res = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "0 []", res.stdout
    _same(d / "serial.usdc", out)


def test_an_existing_dask_cluster_at_scheduler_bakes_the_serial_result(shot, tmp_path):
    """--scheduler ADDRESS: a cluster started apart, its worker started as the README tells
    (USD single-threaded), bakes the regions; the result is the serial bake and nothing is
    left beside OUT."""
    pytest.importorskip("dask.distributed")
    from dask.distributed import LocalCluster

    from usd_layered_ground.regions.dask import WORKER_ENV

    d, inp = shot
    shutil.copy(inp, tmp_path / inp.name)
    out = tmp_path / "out.usdc"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                      env=dict(WORKER_ENV)) as cluster:
        assert main(["bake", str(tmp_path / inp.name), str(out), "--scheduler", cluster.scheduler_address,
                     "--regions", "2", "--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8", "-qq"]) == 0
        assert len(cluster.scheduler.workers) == 1  # the cluster is still the user's: not stopped
    _same(d / "serial.usdc", out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["crowd.usda", "out.usdc"]


def _cancelled_once(marker: str, real):
    """A region task that the scheduler 'forgets' the first time (CancelledError), then runs."""
    def task(fields, k, n, plan=None, stop=None):
        import os

        if k == 1 and not os.path.exists(marker):
            open(marker, "w").close()
            from concurrent.futures import CancelledError

            raise CancelledError("already forgotten")
        return real(fields, k, n, plan, stop)
    return task


def test_a_region_task_the_scheduler_forgets_goes_again(shot, tmp_path, monkeypatch):
    """A cancelled region task (Dask's "already forgotten") is submitted again: the result is
    still the serial bake."""
    pytest.importorskip("dask.distributed")
    from dask.distributed import LocalCluster

    from usd_layered_ground.regions import dask as farm

    d, inp = shot
    shutil.copy(inp, tmp_path / inp.name)
    out = tmp_path / "out.usdc"
    monkeypatch.setattr(farm, "_bake_region", _cancelled_once(str(tmp_path / "forgot"), farm._bake_region))
    monkeypatch.setattr(farm, "RETRIES", 0)  # (Dask's own retries would run it again unseen)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        farm.bake_on_dask(req(tmp_path / inp.name, out), 2, scheduler=cluster.scheduler_address)
    assert (tmp_path / "forgot").exists()
    _same(d / "serial.usdc", out)


#: the scattered plans of the next test, and its marker (a module's: its task is pickled by reference)
_SCATTERED: dict = {}


def _plan_lost_once(fields, k, n, plan=None, stop=None):
    """A region task whose first run loses the scattered plan with its worker, then runs."""
    from usd_layered_ground.regions import dask as farm

    marker = _SCATTERED["marker"]
    if k == 1 and not marker.exists():
        marker.touch()
        _SCATTERED["plans"][0].cancel()  # the plan, gone with its worker
        from concurrent.futures import CancelledError

        raise CancelledError("lost with its worker")
    return _SCATTERED["real"](fields, k, n, plan, stop)


def test_a_region_task_cancelled_with_the_scattered_plan_goes_again_with_it_scattered_anew(
        shot, tmp_path, monkeypatch):
    """A worker that stops answering is restarted by the scheduler, and the scattered plan it
    held is lost with it: the cancelled region task goes again with the plan scattered anew."""
    pytest.importorskip("dask.distributed")
    from dask.distributed import Client, LocalCluster

    from usd_layered_ground.regions import dask as farm

    d, inp = shot
    shutil.copy(inp, tmp_path / inp.name)
    out = tmp_path / "out.usdc"
    real_scatter = Client.scatter

    def scatter(self, *args, **kwargs):
        got = real_scatter(self, *args, **kwargs)
        _SCATTERED["plans"].append(got)
        return got

    _SCATTERED.update(plans=[], marker=tmp_path / "lost", real=farm._bake_region)
    monkeypatch.setattr(Client, "scatter", scatter)
    monkeypatch.setattr(farm, "_bake_region", _plan_lost_once)
    monkeypatch.setattr(farm, "RETRIES", 0)
    try:
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
            farm.bake_on_dask(req(tmp_path / inp.name, out), 2, scheduler=cluster.scheduler_address)
        assert (tmp_path / "lost").exists() and len(_SCATTERED["plans"]) == 2  # scattered anew, once
    finally:
        _SCATTERED.clear()
    _same(d / "serial.usdc", out)


def test_workers_that_cannot_read_outs_folder_are_refused_in_one_line(shot, tmp_path, monkeypatch, capsys):
    """A remote cluster whose workers do not share OUT's filesystem: one line saying so,
    exit 2, before any region is baked; the probe file it wrote is gone."""
    pytest.importorskip("dask.distributed")
    from dask.distributed import LocalCluster

    from usd_layered_ground.regions import dask as farm

    d, inp = shot
    monkeypatch.setattr(farm, "_sees", lambda path, token: False)  # the workers run in this process here
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        assert main(["bake", str(inp), str(tmp_path / "out.usdc"), "--scheduler", cluster.scheduler_address,
                     "--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8", "-qq"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert f"cannot read @{tmp_path.resolve()}@" in line and "shared filesystem" in line, line
    assert list(tmp_path.iterdir()) == []
