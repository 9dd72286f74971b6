"""Keyed parameters: the rules' parameters authored with time samples on the
ground prim are read at every frame (held between samples, linear where USD
interpolates the type). Oracles: a bake whose keys never change the value is
the unkeyed bake; before a key changes anything, a ramp is the bake of its
first value; a still collider wakes when a key changes its rules."""

from __future__ import annotations

import shutil
import signal

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

from usd_layered_ground.baking.baker import Baker, BakeRequest
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.errors import Interrupted
from usd_layered_ground.params import ParamSources
from usd_layered_ground.params.keyed import Keyed

from ..conftest import SAMPLES
from ..helpers import cli, one_error_line

GRID = {"cell_size": 0.05, "layer_count": 6, "tile_size": 16}


def keyed_shot(tmp_path, sample: str, name: str, keys: dict, type_=Sdf.ValueTypeNames.Float, folder="k"):
    d = tmp_path / folder
    d.mkdir(exist_ok=True)
    path = d / f"{sample}.usda"
    shutil.copy(SAMPLES / f"{sample}.usda", path)
    st = Usd.Stage.Open(str(path))
    attr = st.GetPrimAtPath("/World/Ground").CreateAttribute(f"layeredGround:{name}", type_)
    for t, v in keys.items():
        attr.Set(v, t)
    st.Save()
    return path


def bake(inp, out, **kw):
    return Baker(BakeRequest(str(inp), str(out), ParamSources(above=[("test", {**GRID, **kw})]),
                             overwrite=True)).run()


def top_heights(path, t) -> float:
    st = Usd.Stage.Open(str(path))
    return max(float(np.asarray(UsdGeom.Mesh(p).GetPointsAttr().Get(t))[:, 2].max())
               for p in st.GetPrimAtPath("/LayeredGround/Layer_000").GetChildren())


def _tile_lines(a, b) -> list[str]:
    d = diff_files(str(a), str(b), rtol=0, atol=0)
    return [line for line in d.lines if not line.startswith("</LayeredGround.layeredGround:")]


def test_keys_that_hold_one_value_bake_as_that_value(tmp_path):
    inp = keyed_shot(tmp_path, "ball_slide", "displacementScale", {1: 2.0, 30: 2.0})
    plain = tmp_path / "plain"
    plain.mkdir()
    shutil.copy(SAMPLES / "ball_slide.usda", plain / "ball_slide.usda")
    bake(inp, inp.parent / "o.usdc")
    bake(plain / "ball_slide.usda", plain / "o.usdc")  # mud's displacement scale is 2
    assert _tile_lines(inp.parent / "o.usdc", plain / "o.usdc") == []
    stage = Usd.Stage.Open(str(inp.parent / "o.usdc"))
    got = stage.GetPrimAtPath("/LayeredGround").GetAttribute("layeredGround:displacementScale")
    assert got.GetTimeSamples() == [1.0, 30.0]  # the keys, authored as they were used


def test_a_ramped_rim_rises_only_after_its_key_changes(tmp_path):
    inp = keyed_shot(tmp_path, "ball_slide", "displacementScale", {1: 0.0, 20: 0.0, 40: 4.0})
    flat = keyed_shot(tmp_path, "ball_slide", "displacementScale", {1: 0.0}, folder="flat")
    bake(inp, inp.parent / "ramp.usdc")
    bake(flat, flat.parent / "ramp.usdc")
    ramp, zero = inp.parent / "ramp.usdc", flat.parent / "ramp.usdc"
    for t in (5, 12, 20):
        assert top_heights(ramp, t) == top_heights(zero, t) == 0.0
    rise = [top_heights(ramp, t) for t in (25, 32, 40, 48)]
    assert rise[0] > 0 and all(b >= a for a, b in zip(rise, rise[1:])) and rise[-1] > 2 * rise[0]


def test_a_still_collider_wakes_when_a_key_changes_its_rules(tmp_path):
    # ball_drop: the ball comes to rest at frame 20 and sits; the rim is keyed up afterwards
    inp = keyed_shot(tmp_path, "ball_drop", "displacementScale", {1: 1.0, 24: 1.0, 30: 3.0})
    report = bake(inp, inp.parent / "o.usdc")
    queries = {f.time: f.inside_queries["/World/Ball"] for f in report.frames}
    assert queries[22] == 0  # still, nothing keyed changes there
    assert all(queries[t] > 0 for t in range(25, 31))  # each frame of the ramp re-runs it
    assert queries[33] == 0  # the key is held again: still again
    assert top_heights(inp.parent / "o.usdc", 30) > top_heights(inp.parent / "o.usdc", 24)


def test_a_keyed_list_and_a_keyed_bool_are_read_at_every_frame(tmp_path):
    inp = keyed_shot(tmp_path, "ball_slide", "ringHeights",
                     {1: [0.1, 0.3, 0.1, 0.0, 0.0, 0.0, 0.0], 30: [0.2, 0.6, 0.2, 0.0, 0.0, 0.0, 0.0]},
                     Sdf.ValueTypeNames.FloatArray)
    bake(inp, inp.parent / "o.usdc")
    k = Keyed(((1.0, (0.0, 1.0)), (3.0, (2.0, 3.0))))
    assert k.at(2.0) == (1.0, 2.0) and k.at(0.0) == (0.0, 1.0) and k.at(9.0) == (2.0, 3.0)
    assert Keyed(((1.0, False), (3.0, True))).at(2.9) is False  # booleans hold


def test_a_grid_parameter_with_time_samples_is_one_line(tmp_path):
    inp = keyed_shot(tmp_path, "ball_slide", "layerCount", {1: 4, 10: 8}, Sdf.ValueTypeNames.Int)
    code, err = cli("bake", inp, tmp_path / "o.usdc")
    line = one_error_line(err)
    assert code == 2 and "layerCount" in line and "cannot be keyed" in line and "displacementScale" in line
    bad = keyed_shot(tmp_path, "ball_slide", "displacementScale", {1: 1.0, 10: -5.0}, folder="bad")
    code, err = cli("bake", bad, tmp_path / "o.usdc")
    line = one_error_line(err)  # every key checked, and the one at fault named with its time
    assert code == 2 and "layeredGround:displacementScale at time 10 = -5: must be" in line, line
    bad = keyed_shot(tmp_path, "ball_slide", "ringHeights", {1: [0.1] * 7, 20: [0.1, 0.3]},
                     Sdf.ValueTypeNames.FloatArray, folder="bad2")
    code, err = cli("bake", bad, tmp_path / "o.usdc")
    line = one_error_line(err)
    assert code == 2 and "ringHeights at time 20 = [0.1, 0.3]: has 2 values but ring_count = 7" in line, line
    assert "Keyed" not in line


def test_a_keyed_bake_stopped_and_resumed_is_the_uninterrupted_one(tmp_path):
    inp = keyed_shot(tmp_path, "ball_slide", "blendFraction", {1: 0.5, 40: 0.9})
    req = BakeRequest(str(inp), str(inp.parent / "o.usdc"),
                      ParamSources(above=[("test", {**GRID, "save_every": 5})]), overwrite=True)
    baker = Baker(req)

    def stop(done, total, t):
        if done == 22:
            baker.request_stop(signal.SIGTERM)

    with pytest.raises(Interrupted):
        baker.run(stop)
    assert Baker(req).run().resumed_at == 22
    ref = keyed_shot(tmp_path, "ball_slide", "blendFraction", {1: 0.5, 40: 0.9}, folder="ref")
    Baker(BakeRequest(str(ref), str(ref.parent / "o.usdc"),
                      ParamSources(above=[("test", {**GRID, "save_every": 5})]), overwrite=True)).run()
    d = diff_files(str(inp.parent / "o.usdc"), str(ref.parent / "o.usdc"), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


def test_a_slice_preview_shows_the_ramp(tmp_path):
    import OpenImageIO as oiio

    from usd_layered_ground.cli import main

    inp = keyed_shot(tmp_path, "ball_slide", "displacementScale", {1: 0.0, 20: 0.0, 40: 4.0})
    out = inp.parent / "o.usdc"
    bake(inp, out)
    for t in (20, 48):
        assert main(["preview", str(out), "--frame", str(t), "--slice", "y=0", "-o",
                     str(tmp_path / f"s{t}.png")]) == 0
    a, b = (oiio.ImageBuf(str(tmp_path / f"s{t}.png")).get_pixels(oiio.FLOAT) for t in (20, 48))
    assert a.shape == b.shape and np.abs(a - b).max() > 0.1  # the rim risen in the slice


def test_a_keyed_enabled_switches_a_collider_on_and_off(tmp_path):
    d = tmp_path / "e"
    d.mkdir()
    inp = d / "ball_slide.usda"
    shutil.copy(SAMPLES / "ball_slide.usda", inp)
    st = Usd.Stage.Open(str(inp))
    attr = st.GetPrimAtPath("/World/Ball").CreateAttribute("layeredGround:enabled", Sdf.ValueTypeNames.Bool)
    attr.Set(False, 1)
    attr.Set(True, 12)
    attr.Set(False, 30)
    st.Save()
    report = bake(inp, d / "o.usdc")
    carved = {f.time: f.carved_faces_new for f in report.frames}
    assert all(carved[t] == 0 for t in range(1, 12)) and all(carved[t] == 0 for t in range(30, 49))
    assert sum(carved[t] for t in range(12, 30)) > 0
    queries = {f.time: f.inside_queries for f in report.frames}
    assert "/World/Ball" not in queries[5] and "/World/Ball" in queries[20]


def test_the_rim_ramp_sample_grows_its_rim_along_the_path(tmp_path):
    """samples/rim_ramp.usda keys displacementScale from 0 (frame 1) to 4 (frame
    48) while the ball slides along x: where it passed early the rim is flat,
    where it passed late the rim stands; keyed at 4 throughout, the early rim stands too."""
    shutil.copy(SAMPLES / "rim_ramp.usda", tmp_path / "rim_ramp.usda")

    def rims(out):
        st = Usd.Stage.Open(str(out))
        def world(p):  # tile-local points (contract v4) through the tile's transform
            m = np.asarray(UsdGeom.Xformable(p).ComputeLocalToWorldTransform(48))
            q = np.asarray(UsdGeom.Mesh(p).GetPointsAttr().Get(48), dtype=np.float64)
            return q @ m[:3, :3] + m[3, :3]

        pts = np.concatenate([world(p) for p in st.GetPrimAtPath("/LayeredGround/Layer_000").GetChildren()])
        side = (np.abs(pts[:, 1]) > 0.24) & (np.abs(pts[:, 1]) < 0.45)
        early = side & (pts[:, 0] > -0.6) & (pts[:, 0] < -0.4)
        late = side & (pts[:, 0] > 0.3) & (pts[:, 0] < 0.5)
        return float(pts[early, 2].max()), float(pts[late, 2].max())

    bake(tmp_path / "rim_ramp.usda", tmp_path / "ramp.usdc")
    early, late = rims(tmp_path / "ramp.usdc")
    assert late > 0.01 and early < 0.1 * late, (early, late)
    bake(tmp_path / "rim_ramp.usda", tmp_path / "flat.usdc", displacement_scale=4.0)  # a flag: one value
    early4, late4 = rims(tmp_path / "flat.usdc")
    assert early4 > 0.02 and early / late < 0.25 * (early4 / late4), (early, late, early4, late4)
