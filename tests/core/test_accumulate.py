"""Trails that fill back in (core.accumulate, ``accumulationRate``).

Oracles: a bake with the rate 0 against one without it, byte for byte; a hole
left by a ball that is gone after the first frame, filled column by column as
the hand computes from the rate and the frame times; its rim settled to within
two ticks of the rate times the time; the same shot authored at 24 and at 48
frames a second, identical at the shared shot times; a keyed rate's integral
worked by hand; the report's volumes against the cells and heights counted in
the state; a region split and a resumed bake against the serial, straight one.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys

import numpy as np
import pytest
from pxr import Sdf, Usd

from samples import authoring as A
from usd_layered_ground.baking import plan as regions
from usd_layered_ground.baking.baker import Baker, BakeRequest
from usd_layered_ground.baking.report import merge_reports, region_report_path, write_region_report
from usd_layered_ground.core import accumulate as acc
from usd_layered_ground.core.settle import depth
from usd_layered_ground.errors import Interrupted
from usd_layered_ground.params import ParamSources
from usd_layered_ground.params.keyed import Keyed
from usd_layered_ground.regions import merge as region_merge
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.usd import contract

GRID = {"cell_size": 0.02, "layer_count": 8, "tile_size": 16}
R = 0.1


def _req(inp, out, region=None, **kw):
    return BakeRequest(str(inp), str(out), ParamSources(above=[("test", {**GRID, **kw})]), overwrite=True,
                       region=region)


def _pit(path, *, fps=24.0, end=48, balls=((0.0, 0.0),), size=(1.0, 1.0), rate=None):
    """Balls sunk half their radius into the ground at the first frame only (keyed off after
    it): their holes and rims are the state when the colliders stop. At 48 fps the shot is
    the 24 fps one at twice the timecodes (its first frame 2)."""
    k = fps / 24.0
    st = A.new_stage(str(path), up="Z", start=k, end=end * k, fps=fps)
    A.add_ground(st, "/World/Ground", size=size)
    for n, (x, y) in enumerate(balls):
        s = A.add_sphere(st, f"/World/B{n}", R, [(k, (x, y, R / 2))])
        on = s.GetPrim().CreateAttribute("layeredGround:enabled", Sdf.ValueTypeNames.Bool)
        on.Set(True, k)
        on.Set(False, 2 * k)
    if rate is not None:  # keyed on the ground prim, at the shot's timecodes
        attr = st.GetPrimAtPath("/World/Ground").CreateAttribute("layeredGround:accumulationRate",
                                                                 Sdf.ValueTypeNames.Float)
        for t, v in rate:
            attr.Set(v, t * k)
    st.Save()
    return path


def _snapshots(baker):
    """Run ``baker``, keeping the state's opacity and displacement after every frame."""
    got = []
    report = baker.run(lambda done, total, t: got.append(
        (t, baker.state.opacity.copy(), baker.state.displacement.copy())))
    return report, got


def test_the_amount_is_the_integral_of_the_keys_by_hand():
    """Keys (timecode 1, 0) and (25, 4) at 24 fps: a ramp over one second, held outside."""
    ramp = Keyed(((1.0, 0.0), (25.0, 4.0)))
    assert acc.amount(ramp, 1, 24.0) == 0.0  # held at 0 before the first key
    assert acc.amount(ramp, 13, 24.0) == pytest.approx(0.5 * 2.0 / 2)  # half a second, 0 to 2
    assert acc.amount(ramp, 25, 24.0) == pytest.approx(2.0)  # one second, 0 to 4: 2 spacings
    assert acc.amount(ramp, 49, 24.0) == pytest.approx(2.0 + 4.0)  # then 4 a second, held
    held = Keyed(((24.0, 3.0), (48.0, 3.0)))
    assert acc.amount(held, 12, 24.0) == pytest.approx(1.5)  # held before its first key: 3 from 0
    assert acc.amount(2.0, 36, 24.0) == 3.0
    a = acc.Accumulation(ramp, 24.0)
    assert a.due(None, 1) == acc.Accrual(source=a)
    got = a.due(25, 49)  # 4 spacings: 4 cells, 4 * TICKS ticks
    assert (got.voxels, got.ticks) == (4, 4 * acc.TICKS)


def test_fewest_ticks_is_exact_on_its_own_multiples():
    q = 0.0137 / acc.TICKS
    m = np.arange(0, 200000, 7, dtype=np.float64)
    assert np.array_equal(acc.fewest_ticks(q * m, q), m)
    x = np.random.default_rng(1).uniform(0, 0.05, 1000)
    k = acc.fewest_ticks(x, q)
    assert (q * k >= x).all() and (q * (k - 1) < x).all()


def test_rate_0_is_the_bake_without_it(tmp_path):
    """accumulationRate 0 authored: the same bytes as none, stamped as before."""
    inp = _pit(tmp_path / "pit.usda", end=12)
    Baker(_req(inp, tmp_path / "none.usda")).run()
    Baker(_req(inp, tmp_path / "zero.usda", accumulation_rate=0.0)).run()
    assert (tmp_path / "none.usda").read_bytes() == (tmp_path / "zero.usda").read_bytes()
    bake = contract.open_bake(str(tmp_path / "zero.usda"))
    assert bake.version < contract.ART_VERSION and bake.param("accumulationRate") is None


def test_a_hole_fills_from_the_bottom_up_at_the_rate(tmp_path):
    """Rate 3 spacings a second at 24 fps, the ball gone after frame 1: A(t) = t / 8, so
    at frame t every column has floor(t / 8) cells back (floor(1 / 8) = 0), its hole
    depth within one spacing of the rate times the time; every rim vertex within two
    ticks of its height less 3 (t - 1) / 24 spacings; the bake is stamped v8 with the
    rate authored."""
    inp = _pit(tmp_path / "pit.usda", end=48)
    b = Baker(_req(inp, tmp_path / "o.usdc", accumulation_rate=3.0))
    report, snaps = _snapshots(b)
    g = b.grid
    _, op0, d0 = snaps[0]
    D0 = depth(op0 == 0)
    assert D0.max() >= 3  # a hole several layers deep
    q = g.spacing / acc.TICKS
    for t, op, d in snaps[1:]:
        fallen = math.floor(t / 8)
        assert np.array_equal(depth(op == 0), np.maximum(D0 - fallen, 0)), t
        # every cell below the hole stays as it was, and the open hole is all that is carved
        assert np.array_equal(op == 0, (np.arange(g.layers)[:, None, None] < np.maximum(D0 - fallen, 0)[None])
                              | ((op0 == 0) & (np.arange(g.layers)[:, None, None] >= D0[None]))), t
        open_ = D0 - fallen > 0
        assert (np.abs(D0 - depth(op == 0) - 3.0 * (t - 1) / 24)[open_] < 1).all()
        want = np.maximum(np.abs(d0) - 3.0 * (t - 1) / 24 * g.spacing, 0.0)
        assert (np.abs(np.abs(d) - want) <= 2 * q + 1e-15).all(), t
        assert (np.sign(d) * np.sign(d0) >= 0).all()
    assert (depth(snaps[-1][1] == 0) == 0).all() and not snaps[-1][2].any()  # all back by t = 48
    bake = contract.open_bake(str(tmp_path / "o.usdc"))
    assert bake.version == contract.ART_VERSION and bake.param("accumulationRate") == 3.0


def test_the_report_counts_the_cells_and_heights_it_adds(tmp_path):
    """Per frame, accumulated volume = cells restored x voxel + the change of the displaced
    volume (every change after the first frame is fresh matter's); the totals sum them."""
    inp = _pit(tmp_path / "pit.usda", end=30)
    b = Baker(_req(inp, tmp_path / "o.usdc", accumulation_rate=2.5))
    report, snaps = _snapshots(b)
    g = b.grid
    voxel, area = g.face_area * g.spacing, g.du * g.dv
    frames = list(report.frames)
    assert frames[0].accumulated_volume_new == 0.0
    total = 0.0
    for f, (_, op0, d0), (_, op1, d1) in zip(frames[1:], snaps, snaps[1:]):
        cells = int(np.count_nonzero(op1)) - int(np.count_nonzero(op0))
        rise = float(np.maximum(d1, 0).sum() - np.maximum(d0, 0).sum()) * area
        assert f.accumulated_volume_new == pytest.approx(cells * voxel + rise, rel=1e-9, abs=1e-15)
        total += f.accumulated_volume_new
    assert any(f.accumulated_volume_new > 0 for f in frames) and any(f.accumulated_volume_new < 0 for f in frames)
    assert report.frames.accumulated_volume == pytest.approx(total, rel=1e-12)
    assert frames[-1].displaced_volume_total == pytest.approx(float(np.maximum(snaps[-1][2], 0).sum()) * area,
                                                              rel=1e-9, abs=1e-15)


def _held(layer, path, t):
    """The value the layer's samples of ``path`` give at t, each held to the next (the writer's
    held keys make that what a reader sees: Usd's interpolation of two equal float samples
    may differ from them in the last bit)."""
    ts = [x for x in layer.ListTimeSamplesForPath(path) if x <= t]
    return None if not ts else np.asarray(layer.QueryTimeSample(path, ts[-1]))


def _shared(a, b, times):
    """Every time-sampled attribute of the two bakes at the shared shot times: bake ``a`` at
    t, ``b`` at 2 t. Returns the values compared."""
    la, lb = Sdf.Layer.FindOrOpen(str(a)), Sdf.Layer.FindOrOpen(str(b))
    paths = []
    la.Traverse("/LayeredGround", lambda p: paths.append(p) if p.IsPropertyPath() and la.ListTimeSamplesForPath(p) else None)
    n = 0
    for path in paths:
        assert lb.ListTimeSamplesForPath(path), path
        for t in times:
            va, vb = _held(la, path, t), _held(lb, path, 2 * t)
            assert (va is None) == (vb is None) and (va is None or np.array_equal(va, vb)), f"{path} at {t}"
            n += 1
    return n


@pytest.mark.parametrize("rate", [None, ((1, 0.5), (20, 6.0), (30, 1.0))], ids=["constant", "keyed"])
def test_24_and_48_frames_a_second_are_the_same_at_shared_times(rate, tmp_path):
    """The same state when the ball is gone (the first frame's): at 24 fps frame t and at 48
    fps frame 2 t, the states and every written value are the same, bit for bit."""
    kw = {"accumulation_rate": 2.7} if rate is None else {}
    ends = {}
    for fps in (24.0, 48.0):
        inp = _pit(tmp_path / f"pit{fps:g}.usda", fps=fps, end=40, rate=rate)
        b = Baker(_req(inp, tmp_path / f"o{fps:g}.usdc", **kw))
        ends[fps] = _snapshots(b)[1]
    s24, s48 = ends[24.0], {t: (op, d) for t, op, d in ends[48.0]}
    assert len(s24) == 40 and len(s48) == 79
    moved = 0
    for t, op, d in s24:
        op2, d2 = s48[2 * t]
        assert np.array_equal(op, op2) and np.array_equal(d, d2), t
        moved += not np.array_equal(d, s24[0][2])
    assert moved > 20 and not np.array_equal(s24[0][1], s24[-1][1])
    assert _shared(tmp_path / "o24.usdc", tmp_path / "o48.usdc", [float(t) for t, _, _ in s24]) > 0


def test_a_keyed_rate_fills_as_its_integral(tmp_path):
    """Keyed 0 at frame 1 to 4 at 25, held: by frame 25 two cells a column, by 49 six."""
    inp = _pit(tmp_path / "pit.usda", end=49, rate=((1, 0.0), (25, 4.0)))
    b = Baker(_req(inp, tmp_path / "o.usdc", layer_count=10, layer_spacing=0.0075))
    _, snaps = _snapshots(b)
    D0 = depth(snaps[0][1] == 0)
    by = {t: depth(op == 0) for t, op, _ in snaps}
    assert D0.max() >= 6
    for t in (13, 24, 25, 37, 49):
        fallen = math.floor(acc.amount(Keyed(((1.0, 0.0), (25.0, 4.0))), t, 24.0) + 1e-9)
        assert np.array_equal(by[t], np.maximum(D0 - fallen, 0)), t
    assert [math.floor(acc.amount(Keyed(((1.0, 0.0), (25.0, 4.0))), t, 24.0) + 1e-9) for t in (13, 25, 49)] == [0, 2, 6]
    out = Usd.Stage.Open(str(tmp_path / "o.usdc"))
    attr = out.GetPrimAtPath("/LayeredGround").GetAttribute("layeredGround:accumulationRate")
    assert attr.GetTimeSamples() == [1.0, 25.0]


BALLS = ((-1.1, -1.1), (1.0, -1.1), (-1.1, 1.0), (0.05, 0.1))


def test_a_region_split_is_the_serial_bake_and_its_reach_is_unchanged(tmp_path):
    """Accumulation acts only where a ball carved or raised the ground: the split's plan
    is the plan without it, and the merged regions (and their report) are the serial bake."""
    inp = _pit(tmp_path / "four.usda", end=20, balls=BALLS, size=(3.0, 3.0))
    kw = {"accumulation_rate": 4.0, "cell_size": 0.04, "layer_count": 6, "tile_size": 8}
    serial = Baker(_req(inp, tmp_path / "serial.usdc", **kw)).run()
    b_on = Baker(_req(inp, regions.region_path(tmp_path / "x.usdc", 1, 3), region=(1, 3), **kw))
    b_off = Baker(_req(inp, regions.region_path(tmp_path / "y.usdc", 1, 3), region=(1, 3),
                       **{**kw, "accumulation_rate": 0.0}))
    assert b_on.plan.fingerprint == b_off.plan.fingerprint
    assert [b_on.plan.window(b_on.grid, k) for k in (1, 2, 3)] == [b_off.plan.window(b_off.grid, k) for k in (1, 2, 3)]
    out = tmp_path / "out.usdc"
    paths = []
    for k in (1, 2, 3):
        b = Baker(_req(inp, regions.region_path(out, k, 3), region=(k, 3), **kw))
        paths.append(write_region_report(b, b.run()))
    region_merge.merge(out)
    d = diff_files(str(tmp_path / "serial.usdc"), str(out), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)
    merged = merge_reports(paths, str(out))
    assert serial.frames.accumulated_volume < 0  # rims settled; holes filled
    assert merged["totals"]["accumulated_volume"] == pytest.approx(serial.frames.accumulated_volume, rel=1e-9)
    for f, row in zip(serial.frames, merged["frames"]):
        assert row["accumulated_volume_new"] == pytest.approx(f.accumulated_volume_new, rel=1e-9, abs=1e-15)


def test_a_bake_stopped_and_resumed_is_the_straight_bake(tmp_path):
    inp = _pit(tmp_path / "pit.usda", end=40)
    kw = {"accumulation_rate": 1.7, "save_every": 5}
    straight = Baker(_req(inp, tmp_path / "straight.usdc", **kw)).run()
    b = Baker(_req(inp, tmp_path / "resumed.usdc", **kw))
    with pytest.raises(Interrupted):
        b.run(lambda done, total, t: done == 17 and b.request_stop(signal.SIGTERM))
    report = Baker(_req(inp, tmp_path / "resumed.usdc", **kw)).run()
    assert report.resumed_at == 17 and report.earlier["accumulated_volume"] != 0
    d = diff_files(str(tmp_path / "straight.usdc"), str(tmp_path / "resumed.usdc"), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)
    from usd_layered_ground.baking.report import write_report
    import json

    write_report(str(tmp_path / "a.json"), straight)
    write_report(str(tmp_path / "b.json"), report)
    ta, tb = (json.loads((tmp_path / f).read_text())["totals"] for f in ("a.json", "b.json"))
    assert ta["accumulated_volume"] == tb["accumulated_volume"] != 0


def test_refine_refuses_it_in_one_line(tmp_path):
    inp = _pit(tmp_path / "pit.usda", end=4)
    (tmp_path / "p.toml").write_text("accumulation_rate = 2.0\n")
    got = subprocess.run([sys.executable, "-m", "usd_layered_ground", "bake", str(inp), str(tmp_path / "o.usdc"),
                          "--refine", "2", "--params", str(tmp_path / "p.toml")], capture_output=True, text=True)
    assert got.returncode == 2 and "Traceback" not in got.stderr
    line = [x for x in got.stderr.splitlines() if "error" in x]
    assert len(line) == 1 and "layeredGround:accumulationRate 0 (not 2" in line[0], got.stderr
    assert not (tmp_path / "o.usdc").exists()


def _carve_edits(bake, edits, frame, centre, radius, layers):
    """An edits layer over ``bake`` that carves, at ``frame``, the faces of the first
    ``layers`` layers whose centres lie within ``radius`` of ``centre`` (a trail sculpted
    in a DCC). Returns the faces carved in the top layer."""
    from pxr import UsdGeom, Vt

    stage = Usd.Stage.Open(str(bake))
    layer = Sdf.Layer.CreateNew(str(edits))
    layer.subLayerPaths.append(bake.name)
    carved = 0
    for k in range(layers):
        for tile in stage.GetPrimAtPath(f"/LayeredGround/Layer_{k:03d}").GetChildren():
            if not tile.GetName().startswith("Tile_"):
                continue
            mesh = UsdGeom.Mesh(tile)
            pts = np.asarray(mesh.GetPointsAttr().Get(frame), dtype=np.float64)
            m = np.asarray(UsdGeom.Xformable(tile).ComputeLocalToWorldTransform(frame))
            w = pts @ m[:3, :3] + m[3, :3]
            quads = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(Usd.TimeCode.EarliestTime())).reshape(-1, 4)
            inside = np.hypot(w[quads, 0].mean(1) - centre[0], w[quads, 1].mean(1) - centre[1]) <= radius
            op = np.asarray(UsdGeom.PrimvarsAPI(tile).GetPrimvar("displayOpacity").Get(frame), dtype=np.float32)
            if not (op[inside] > 0).any():
                continue
            new = op.copy()
            new[inside] = 0.0
            spec = Sdf.CreatePrimInLayer(layer, tile.GetPath())
            a = Sdf.AttributeSpec(spec, "primvars:displayOpacity", Sdf.ValueTypeNames.FloatArray)
            layer.SetTimeSample(a.path, frame, Vt.FloatArray.FromNumpy(new))
            carved += int(inside.sum()) if k == 0 else 0
    layer.Save()
    return carved


def test_an_edited_trail_fills_on_from_the_edit(tmp_path):
    """A re-bake with an edits layer that carves a 3-layer trench at frame 12: from there on
    it fills as the rate says, from frame 12's state (A(t) - A(12) whole cells by frame t)."""
    inp = _pit(tmp_path / "pit.usda", end=36)
    out = tmp_path / "o.usdc"
    Baker(_req(inp, out, accumulation_rate=2.0)).run()
    assert _carve_edits(out, tmp_path / "edits.usda", 12.0, (0.2, 0.0), 0.06, 3) > 0
    b = Baker(BakeRequest(str(inp), str(out), ParamSources(above=[("test", {**GRID, "accumulation_rate": 2.0})]),
                          edits=str(tmp_path / "edits.usda")))
    _, snaps = _snapshots(b)
    g = b.grid
    xs = g.x0 + g.du * (np.arange(g.nu) + 0.5)
    ys = g.y0 + g.dv * (np.arange(g.nv) + 0.5)
    trench = np.hypot(xs[None, :] - 0.2, ys[:, None]) <= 0.06
    by = {t: depth(op == 0) for t, op, _ in snaps}
    assert min(by) == 13  # the frames after the edit
    for t in by:  # A(t) = t / 12: whole cells since frame 12
        fallen = math.floor(t / 12) - 1
        assert (by[t][trench] == max(3 - fallen, 0)).all(), t
    assert (by[36][trench] == 1).all() and not (by[36][~trench] > 0).any()
