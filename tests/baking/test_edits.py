"""Edits that survive a re-bake: ``usdlayer bake IN OUT --edits EDITS`` and ``usdlayer edits``.

Oracles: the bake before the edit (frames before it, tiles it does not reach),
a bake from scratch of the shot without the collider whose footprint the edit
fills (carving after the edit), the edited values themselves, the rest surface.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, Vt

import usd_layered_ground as lg
from usd_layered_ground.cli import main
from samples import authoring as A
from samples.make_samples import make_revisit

from ..conftest import read_layer

GRID = ["--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8", "-qq"]
FRAMES = 24
F = 9  #: the edited frame: the first ball has left, the second is not there yet
PRESS = (-0.25, 0.0)


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """The shot, its bake (kept as ``orig.usdc``) and the same shot with the first ball off."""
    d = tmp_path_factory.mktemp("edits")
    shot = d / "shot.usda"
    make_revisit(str(shot), frames=FRAMES)
    assert main(["bake", str(shot), str(d / "orig.usdc"), *GRID]) == 0
    alone = d / "alone.usda"  # the oracle: the second ball alone
    make_revisit(str(alone), frames=FRAMES)
    st = Usd.Stage.Open(str(alone))
    st.GetPrimAtPath("/World/Press").GetAttribute("layeredGround:enabled").Set(False)
    st.Save()
    assert main(["bake", str(alone), str(d / "alone.usdc"), *GRID]) == 0
    return d


def _fresh(baked, tmp_path):
    """A copy of the shot and its bake to edit, in tmp_path."""
    shutil.copy(baked / "shot.usda", tmp_path / "shot.usda")
    shutil.copy(baked / "orig.usdc", tmp_path / "out.usdc")
    return tmp_path / "shot.usda", tmp_path / "out.usdc"


def _layers(path, t, layers=4):
    st = Usd.Stage.Open(str(path))
    return [read_layer(st, k, t) for k in range(layers)]


def test_an_edit_that_fills_a_footprint_is_the_state_and_a_later_pass_carves_it_again(baked, tmp_path, capsys):
    shot, out = _fresh(baked, tmp_path)
    edits = tmp_path / "edits.usda"
    assert A.fill_edits(str(out), str(edits), F, PRESS, 0.3) > 0
    before = _layers(out, F)
    assert any(c.any() for _, c, _ in before), "the first ball left a footprint to fill"
    text = edits.read_bytes()
    size = out.stat().st_size
    assert main(["bake", str(shot), str(out), *GRID[:-1], "-q", "--edits", str(edits)]) == 0
    # the frames from 9 on are re-baked: appended, their old samples would be dead bytes; the
    # finished re-bake is written anew, compactly
    assert out.stat().st_size < 1.25 * size
    err = capsys.readouterr().err
    assert "still holds its values at every frame" in err and "mute or remove" in err
    assert edits.read_bytes() == text  # the edits layer is the artist's: never written
    assert main(["validate", str(out)]) == 0
    # Every frame before the edit is OUT's, exactly.
    for t in range(1, F):
        for (h0, c0, n0), (h1, c1, n1) in zip(_layers(baked / "orig.usdc", t), _layers(out, t)):
            assert np.array_equal(h0, h1, equal_nan=True) and np.array_equal(c0, c1), t
            assert np.array_equal(n0, n1, equal_nan=True), t
    # At the edited frame the state is the edited one: the footprint filled, the top layer
    # back on the rest surface there, the rim normals below gone back to the rest's.
    g = lg.open_bake(out).grid
    fx, fy = np.meshgrid(g.x0 + (np.arange(g.nu) + 0.5) * g.du, g.y0 + (np.arange(g.nv) + 0.5) * g.dv)
    inside = np.hypot(fx - PRESS[0], fy - PRESS[1]) <= 0.3
    vx, vy = np.meshgrid(g.x0 + np.arange(g.nu + 1) * g.du, g.y0 + np.arange(g.nv + 1) * g.dv)
    ring = np.hypot(vx - PRESS[0], vy - PRESS[1]) <= 0.3
    at_f = _layers(out, F)
    for k, ((h0, c0, _), (h1, c1, n1)) in enumerate(zip(before, at_f)):
        assert not c1[inside].any() and np.array_equal(c1[~inside], c0[~inside]), k
        if k:
            assert np.array_equal(n1[ring], np.tile([0, 0, 1], (ring.sum(), 1))), k
    assert np.array_equal(at_f[0][0][ring], np.zeros(ring.sum()))
    # Later frames: carving is the second ball's alone, as a bake without the first gives,
    # and its pass carves the filled footprint again.
    for t in range(F + 1, FRAMES + 1):
        for k, ((_, c0, _), (_, c1, _)) in enumerate(zip(_layers(baked / "alone.usdc", t), _layers(out, t))):
            assert np.array_equal(c0, c1), (t, k)
    assert not _layers(out, F + 1)[0][1][inside].any()
    assert _layers(out, FRAMES)[0][1][inside].sum() > 10
    # Composed over the new OUT, the edits layer changes nothing at its own frame.
    assert main(["edits", str(out), str(edits)]) == 0
    assert "0 edits at 0 frames" in capsys.readouterr().out


def _corner_edit(path, out, frame, faces=(0, 1, 8, 9)):
    """An edits layer carving a few faces of the top layer's far corner tile, away from both balls."""
    layer = Sdf.Layer.CreateNew(str(path))
    layer.subLayerPaths.append(out.name)
    spec = Sdf.CreatePrimInLayer(layer, "/LayeredGround/Layer_000/Tile_004_004")
    a = Sdf.AttributeSpec(spec, "primvars:displayOpacity", Sdf.ValueTypeNames.FloatArray)
    v = np.ones(64, np.float32)
    v[list(faces)] = 0.0
    layer.SetTimeSample(a.path, frame, Vt.FloatArray.FromNumpy(v))
    layer.Save()


def test_the_rebake_continues_the_simulation_as_the_bake_did_where_the_edit_does_not_reach(baked, tmp_path):
    """The state read back from OUT (float32 heights, rim locks found in the normals) continues
    the method: away from the edit, every later frame is the original bake's (float32 rounding)."""
    shot, out = _fresh(baked, tmp_path)
    edits = tmp_path / "edits.usda"
    _corner_edit(edits, out, F)
    report = lg.bake(shot, out, edits=edits, cell_size=0.05, layer_count=4, tile_size=8)  # the API's keyword
    assert list(report.edits.frames) == [F] and main(["validate", str(out)]) == 0
    for t in range(1, FRAMES + 1):
        for k, ((h0, c0, n0), (h1, c1, n1)) in enumerate(zip(_layers(baked / "orig.usdc", t), _layers(out, t))):
            if k == 0 and t >= F:  # the edited corner faces are carved from the edit on, and only they
                assert c1[32:34, 32:34].all() and not c0[32:34, 32:34].any()
                c1 = c1.copy()
                c1[32:34, 32:34] = False
            assert np.array_equal(c0, c1), (t, k)
            np.testing.assert_allclose(h1, h0, rtol=0, atol=1e-6, err_msg=f"heights, frame {t}, layer {k}")
            np.testing.assert_allclose(n1, n0, rtol=0, atol=1e-5, err_msg=f"normals, frame {t}, layer {k}")


def test_the_copy_of_out_is_written_back_beside_the_frames_and_no_thread_outlives_the_rebake(
        baked, tmp_path, monkeypatch):
    """The copy of OUT is fsynced in a thread of its own while the frames after the edit bake;
    the re-bake waits for it before its final save, and leaves no thread running."""
    import threading

    from usd_layered_ground.baking import with_edits

    started = []

    def watched(path):
        thread = real(path)
        started.append((thread, str(path)))
        return thread

    real = with_edits._write_back
    monkeypatch.setattr(with_edits, "_write_back", watched)
    shot, out = _fresh(baked, tmp_path)
    edits = tmp_path / "edits.usda"
    _corner_edit(edits, out, F)
    lg.bake(shot, out, edits=edits, cell_size=0.05, layer_count=4, tile_size=8)
    assert [p for _, p in started] == [str(tmp_path / "out.partial.usdc")]
    assert not started[0][0].is_alive()
    assert not [t for t in threading.enumerate() if t.name.startswith("usdlayer-")]


def test_an_empty_edits_layer_rebakes_to_the_bake_itself(baked, tmp_path):
    shot, out = _fresh(baked, tmp_path)
    empty = tmp_path / "empty.usda"
    empty.write_text(f"#usda 1.0\n(\n    subLayers = [@{out.name}@]\n)\n")
    same = tmp_path / "same.usda"  # a DCC that wrote OUT's own values back: no edit either
    layer = Sdf.Layer.CreateNew(str(same))
    spec = Sdf.CreatePrimInLayer(layer, "/LayeredGround/Layer_000/Tile_002_001")
    a = Sdf.AttributeSpec(spec, "primvars:displayOpacity", Sdf.ValueTypeNames.FloatArray)
    st = Usd.Stage.Open(str(out))
    value = st.GetPrimAtPath(spec.path).GetAttribute(a.name).Get(F)
    layer.SetTimeSample(a.path, F, value)
    layer.Save()
    for edits in (empty, same):
        assert main(["bake", str(shot), str(out), *GRID, "--edits", str(edits)]) == 0
        assert main(["diff", str(baked / "orig.usdc"), str(out), "--rtol", "0", "--atol", "0"]) == 0
    assert not list(tmp_path.glob("*.partial.*"))


def test_sculpted_points_are_the_top_layer_and_its_normals_follow(baked, tmp_path, capsys):
    shot, out = _fresh(baked, tmp_path)
    path = "/LayeredGround/Layer_000/Tile_004_000"  # far from both balls
    st = Usd.Stage.Open(str(out))
    pts = np.asarray(st.GetPrimAtPath(path).GetAttribute("points").Get(F), np.float32)
    del st
    bump = pts.copy()
    x, y = bump[:, 0] - bump[:, 0].mean(), bump[:, 1] - bump[:, 1].mean()
    bump[:, 2] += (0.05 * np.exp(-(x * x + y * y) / 0.01)).astype(np.float32)
    layer = Sdf.Layer.CreateNew(str(tmp_path / "edits.usda"))
    spec = Sdf.CreatePrimInLayer(layer, path)
    a = Sdf.AttributeSpec(spec, "points", Sdf.ValueTypeNames.Point3fArray)
    layer.SetTimeSample(a.path, F, Vt.Vec3fArray.FromNumpy(bump))
    layer.Save()
    assert main(["edits", str(out), layer.realPath]) == 0
    assert f"{path}.points  frame {F}  " in capsys.readouterr().out
    assert main(["bake", str(shot), str(out), *GRID, "--edits", layer.realPath]) == 0
    st = Usd.Stage.Open(str(out))
    tile = st.GetPrimAtPath(path)
    for t in (F, F + 1):  # the sculpt is the state, and the next frame holds it (no collider near)
        assert np.array_equal(np.asarray(tile.GetAttribute("points").Get(t)), bump), t
    # later, the second ball's rim rises over the sculpt: heights only grow (the rules' maximum)
    assert (np.asarray(tile.GetAttribute("points").Get(FRAMES))[:, 2] >= bump[:, 2]).all()
    assert np.array_equal(np.asarray(tile.GetAttribute("points").Get(F - 1)), pts)
    # the normals are the sculpted geometry's (central differences, inside the tile)
    h = bump[:, 2].astype(np.float64).reshape(9, 9)
    dx, dy = np.gradient(h, 0.05, axis=1), np.gradient(h, 0.05, axis=0)
    n = np.stack([-dx, -dy, np.ones_like(h)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    got = np.asarray(UsdGeom.Mesh(tile).GetPrim().GetAttribute("primvars:normals").Get(F)).reshape(9, 9, 3)
    np.testing.assert_allclose(got[1:-1, 1:-1], n[1:-1, 1:-1], atol=1e-6)


def _bad(tmp_path, out, tile, attr, typ, value, t=F, default=False):
    p = tmp_path / "bad.usda"
    layer = Sdf.Layer.CreateNew(str(p)) if not p.exists() else Sdf.Layer.FindOrOpen(str(p))
    layer.Clear()
    spec = Sdf.CreatePrimInLayer(layer, tile)
    a = Sdf.AttributeSpec(spec, attr, typ)
    value = (Vt.FloatArray if typ == _OP else Vt.Vec3fArray)(value)
    if default:
        a.default = value
    else:
        layer.SetTimeSample(a.path, t, value)
    layer.Save()
    return p


_OP, _PTS = Sdf.ValueTypeNames.FloatArray, Sdf.ValueTypeNames.Point3fArray


@pytest.mark.parametrize("tile, attr, typ, value, t, default, needle", [
    ("Layer_000/Tile_001_001", "primvars:displayOpacity", _OP, [1.0] * 63, F, False, "has 63 values"),
    ("Layer_000/Tile_001_001", "primvars:displayOpacity", _OP, [1.5] * 64, F, False, "opacity 1.5 at face 0"),
    ("Layer_000/Tile_009_000", "primvars:displayOpacity", _OP, [1.0] * 64, F, False, "is no tile"),
    ("Layer_007/Tile_000_000", "primvars:displayOpacity", _OP, [1.0] * 64, F, False, "is no layer"),
    ("Layer_000/Tile_001_001", "primvars:displayOpacity", _OP, [1.0] * 64, F + 0.5, False, "no baked frame"),
    ("Layer_000/Tile_001_001", "primvars:displayOpacity", _OP, [1.0] * 64, F, True, "default value"),
    ("Layer_001/Tile_001_001", "points", _PTS, [(0, 0, 0)] * 81, F, False, "below the top one"),
    ("Layer_000/Tile_001_001", "points", _PTS, [(0, 0, 0)] * 81, F, False, "sideways"),
], ids=["length", "range", "tile", "layer", "time", "default", "lower-points", "sideways"])
def test_edits_that_do_not_fit_the_contract_are_refused_before_anything_is_written(
        baked, tmp_path, capsys, tile, attr, typ, value, t, default, needle):
    shot, out = _fresh(baked, tmp_path)
    bad = _bad(tmp_path, out, f"/LayeredGround/{tile}", attr, typ, value, t, default)
    text, held = bad.read_bytes(), out.read_bytes()
    for argv in (["bake", str(shot), str(out), *GRID, "--edits", str(bad)], ["edits", str(out), str(bad)]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0] and f"</LayeredGround/{tile.split('/')[0]}" in err[0], err
    assert out.read_bytes() == held and bad.read_bytes() == text
    assert not list(tmp_path.glob("*.partial.*"))


def test_edits_need_the_bake_of_this_shot(baked, tmp_path, capsys):
    shot, out = _fresh(baked, tmp_path)
    edits = tmp_path / "edits.usda"
    other = tmp_path / "other.usdc"  # a layer of edits made over another bake
    shutil.copy(out, other)
    _corner_edit(edits, other, F)
    for cmd in (["bake", str(shot), str(out), *GRID, "--edits", str(edits)], ["edits", str(out), str(edits)]):
        assert main(cmd) == 2
        assert "sublayers @other.usdc@, not the bake" in capsys.readouterr().err
    assert out.read_bytes() == (baked / "orig.usdc").read_bytes()
    _corner_edit(edits, out, F)
    assert main(["bake", str(shot), str(tmp_path / "none.usdc"), *GRID, "--edits", str(edits)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["bake", str(shot), str(out), "--cell-size", "0.05", "--layer-count", "5", "--tile-size", "8", "-qq",
                 "--edits", str(edits)]) == 2
    assert "is not this bake" in capsys.readouterr().err
    assert main(["bake", str(shot), str(out), *GRID, "--preset", "sand", "--edits", str(edits)]) == 2
    assert "it was baked with" in capsys.readouterr().err  # a mud bake, re-baked as sand
    moved = tmp_path / "moved"  # a copy of the bake away from its input
    moved.mkdir()
    shutil.copy(out, moved / "out.usdc")
    _corner_edit(moved / "edits.usda", moved / "out.usdc", F)
    assert main(["bake", str(shot), str(moved / "out.usdc"), *GRID, "--edits", str(moved / "edits.usda")]) == 2
    assert "its sublayer @shot.usda@ does not resolve from its folder" in capsys.readouterr().err


@pytest.fixture(scope="module")
def sand(baked):
    """The shot baked with sand: conserve mode, refill and settling on."""
    assert main(["bake", str(baked / "shot.usda"), str(baked / "sand.usdc"), *GRID, "--preset", "sand"]) == 0
    return baked / "sand.usdc"


def _bump_edit(path, out, frame, tile="/LayeredGround/Layer_000/Tile_004_004"):
    """An edits layer sculpting a steep bump into the top layer's far corner tile, away from both balls."""
    st = Usd.Stage.Open(str(out))
    pts = np.asarray(st.GetPrimAtPath(tile).GetAttribute("points").Get(frame), np.float32)
    del st
    bump = pts.copy()
    x, y = bump[:, 0] - bump[:, 0].mean(), bump[:, 1] - bump[:, 1].mean()
    bump[:, 2] += (0.1 * np.exp(-(x * x + y * y) / 0.002)).astype(np.float32)
    layer = Sdf.Layer.CreateNew(str(path))
    layer.subLayerPaths.append(out.name)
    a = Sdf.AttributeSpec(Sdf.CreatePrimInLayer(layer, tile), "points", Sdf.ValueTypeNames.Point3fArray)
    layer.SetTimeSample(a.path, frame, Vt.Vec3fArray.FromNumpy(bump))
    layer.Save()
    return bump


def test_a_sand_rebake_computes_the_frames_before_the_edit_again_to_the_last_bit(baked, sand, tmp_path,
                                                                                monkeypatch):
    """Conserve mode's books and settling's active tiles are not in OUT: the re-bake computes
    the frames before the edit again. Oracle: the sand bake itself, in this process. At every
    frame up to the edit, the re-bake's ground state, each collider's books and the tiles
    settling acts on are the bake's, exactly; OUT keeps its frames before the edit; at the
    edit its state is the edit; after it the sculpted bump settles, as a collider's rim does."""
    import usd_layered_ground.baking.baker as baker_mod
    from usd_layered_ground import api

    seen: dict[str, list] = {}
    real_step = baker_mod.step

    def recording(key):
        def step(state, *args, ledger=None, active=None, **kw):
            got = real_step(state, *args, ledger=ledger, active=active, **kw)
            seen[key].append((state.displacement.copy(), state.opacity.copy(), state.normals_tile(1, 2, 2).copy(),
                              dict(ledger.carved), dict(ledger.displaced), set(active)))
            return got
        return step

    def bake(out, key, edits=None):
        seen[key] = []
        monkeypatch.setattr(baker_mod, "step", recording(key))
        baker_mod.Baker(api.request(tmp_path / "shot.usda", out, edits=edits, cell_size=0.05, layer_count=4, tile_size=8,
                                    preset="sand", overwrite=True)).run()

    shutil.copy(baked / "shot.usda", tmp_path / "shot.usda")
    bake(tmp_path / "again.usdc", "bake")
    assert main(["diff", str(sand), str(tmp_path / "again.usdc"), "--rtol", "0", "--atol", "0"]) == 0
    out = tmp_path / "out.usdc"
    shutil.copy(sand, out)
    bump = _bump_edit(tmp_path / "edits.usda", out, F)
    bake(out, "re-bake", tmp_path / "edits.usda")
    assert len(seen["re-bake"]) == FRAMES == len(seen["bake"])
    assert any(b[4] for b in seen["bake"][:F]) and any(b[5] for b in seen["bake"][:F])  # books, settling
    for t, (a, b) in enumerate(zip(seen["bake"][:F], seen["re-bake"][:F]), start=1):
        assert all(np.array_equal(x, y) for x, y in zip(a[:3], b[:3])) and a[3:] == b[3:], t
    assert main(["validate", str(out)]) == 0
    for t in range(1, F):
        for k, ((h0, c0, n0), (h1, c1, n1)) in enumerate(zip(_layers(sand, t), _layers(out, t))):
            assert np.array_equal(c0, c1) and np.array_equal(h0, h1, equal_nan=True), (t, k)
            assert np.array_equal(n0, n1, equal_nan=True), (t, k)
    st = Usd.Stage.Open(str(out))
    tile = st.GetPrimAtPath("/LayeredGround/Layer_000/Tile_004_004")
    at = [np.asarray(tile.GetAttribute("points").Get(t))[:, 2] for t in (F, FRAMES)]
    assert np.array_equal(at[0], bump[:, 2])  # the edit, exactly
    # then its steep sides flatten, as settling does to a rim (a collider's rise only adds)
    assert at[1].max() < 0.9 * at[0].max()


def test_a_rebake_computed_again_agrees_with_one_read_back(baked, tmp_path):
    """The two ways a re-bake reaches its state at the edit, on a bake where both apply: read
    back from OUT's samples, or computed again from the first frame. Opacities agree exactly,
    heights and normals to float32 rounding (what OUT's points hold)."""
    from usd_layered_ground import api
    from usd_layered_ground.baking.baker import Baker

    outs = []
    for recompute in (False, True):
        d = tmp_path / str(recompute)
        d.mkdir()
        shot, out = _fresh(baked, d)
        edits = d / "edits.usda"
        _corner_edit(edits, out, F)
        baker = Baker(api.request(shot, out, edits=edits, cell_size=0.05, layer_count=4, tile_size=8))
        assert baker.rebake.recompute is False
        baker.rebake.recompute = recompute
        baker.run()
        outs.append(out)
    for t in range(1, FRAMES + 1):
        for k, ((h0, c0, n0), (h1, c1, n1)) in enumerate(zip(_layers(outs[0], t), _layers(outs[1], t))):
            assert np.array_equal(c0, c1), (t, k)
            np.testing.assert_allclose(h1, h0, rtol=0, atol=1e-6, err_msg=f"heights, frame {t}, layer {k}")
            np.testing.assert_allclose(n1, n0, rtol=0, atol=1e-5, err_msg=f"normals, frame {t}, layer {k}")


def test_rim_locks_are_found_again_in_the_normals_and_a_restored_face_loses_its_rim():
    """core.edits alone: the locks a bake holds in memory come back from its normals."""
    from usd_layered_ground.core.displacement import top_normals
    from usd_layered_ground.core.edits import FrameEdits, apply_edits, infer_locked
    from usd_layered_ground.core.grid import Grid, rest_normals
    from usd_layered_ground.core.state import GroundState

    g = Grid(x0=0.0, y0=0.0, du=0.1, dv=0.1, nu=16, nv=16, layers=3, spacing=0.1, tile=8)
    state = GroundState(g, np.zeros((17, 17)))
    vj, vi = np.mgrid[0:17, 0:17]
    bump = 0.05 * np.exp(-((vj - 8.0) ** 2 + (vi - 8.0) ** 2) / 6.0)
    state.set_displacement((0, 17, 0, 17), bump)
    locked = np.zeros((17, 17), dtype=bool)
    top_normals(state, (0, 17, 0, 17), locked)  # the geometry's normals everywhere
    rim = [(6, 7), (6, 8), (7, 6), (9, 10), (8, 7)]  # some vertices turned toward a collider
    for k in (0, 1):
        state.set_normals(k, np.array([a for a, _ in rim]), np.array([b for _, b in rim]),
                          np.tile([0.6, 0.0, 0.8], (len(rim), 1)))
    for a, b in rim:
        locked[a, b] = True
    assert np.array_equal(infer_locked(state), locked)
    # carve the face between (6, 7) and (7, 8) on layers 0 and 1, then restore it by an edit
    state.opacity[:2, 6, 7] = 0
    state.take_dirty()
    fe = FrameEdits(opacity={(k, 0, 0): np.full((8, 8), 255, np.uint8) for k in (0, 1)})
    apply_edits(state, locked, fe)
    freed = [(6, 7), (6, 8), (7, 7), (7, 8)]  # the restored face's vertices
    for a, b in freed:
        assert not locked[a, b]
        np.testing.assert_array_equal(state.normals_tile(1, 0, 0)[a, b], [0, 0, 1])  # rest, below
    assert locked[7, 6] and locked[9, 10]  # other rims stay
    # the top layer's freed vertices take their geometry's normal again
    np.testing.assert_allclose(state.normals_tile(0, 0, 0)[6, 7], rest_normals(bump, 0.1, 0.1)[6, 7], atol=1e-7)
    assert {(0, 0, 0), (1, 0, 0)} <= set(state.take_dirty())  # (and the tile across the seam at vi = 8)


@pytest.mark.parametrize("preset", ["mud", "sand"])
def test_a_stopped_rebake_leaves_out_as_it_was_and_run_again_continues_it(baked, sand, tmp_path, preset):
    """Stopped, a re-bake leaves OUT as it was and its partial file at its last checkpoint;
    the same re-bake run again continues it, to the re-bake that was never stopped (for sand,
    whose frames before the edit are computed again, too). A partial re-bake of other edits
    is discarded with a warning, and the re-bake starts again from OUT."""
    from usd_layered_ground import api
    from usd_layered_ground.baking.baker import Baker
    from usd_layered_ground.errors import Interrupted

    shutil.copy(baked / "shot.usda", tmp_path / "shot.usda")
    orig = baked / "orig.usdc" if preset == "mud" else sand
    shot, out, whole = tmp_path / "shot.usda", tmp_path / "out.usdc", tmp_path / "whole.usdc"
    kw = dict(cell_size=0.05, layer_count=4, tile_size=8, preset=preset)

    def never_stopped(faces):
        shutil.copy(orig, whole)
        _corner_edit(tmp_path / "whole_edits.usda", whole, F, faces)
        lg.bake(shot, whole, edits=tmp_path / "whole_edits.usda", **kw)

    def stopped():
        shutil.copy(orig, out)
        baker = Baker(api.request(shot, out, edits=edits, **kw))
        with pytest.raises(Interrupted, match="is as it was; its partial re-bake .* run the same re-bake again"):
            baker.run(lambda done, total, t: baker.request_stop() if t >= F + 3 else None)

    edits = tmp_path / "edits.usda"
    _corner_edit(edits, out, F)
    never_stopped((0, 1, 8, 9))
    stopped()
    held = out.read_bytes()
    partial = tmp_path / "out.partial.usdc"
    assert partial.exists() and held == orig.read_bytes()
    report = lg.bake(shot, out, edits=edits, **kw)
    assert report.resumed_at == F + 3 and not partial.exists()
    assert main(["diff", str(whole), str(out), "--rtol", "0", "--atol", "0"]) == 0
    # stopped again, then run with other edits: the partial is of the old edits, and goes
    stopped()
    edits.unlink()
    _corner_edit(edits, out, F, faces=(0, 9))
    with pytest.warns(UserWarning, match="discarding the partial re-bake"):
        report = lg.bake(shot, out, edits=edits, **kw)
    assert report.resumed_at == F
    never_stopped((0, 9))
    assert main(["diff", str(whole), str(out), "--rtol", "0", "--atol", "0"]) == 0


@pytest.mark.parametrize("which", ["rest-key", "held-key"])
def test_an_edit_where_the_bake_keyed_the_edited_frame_for_a_later_change_keeps_earlier_frames(
        baked, tmp_path, which):
    """The bake keys a tile at F for a change at F + 1: a rest key (its first change) or a held
    key (a change after a gap). An edit at F replaces that key; the frames before F still read
    the bake's values, and the result validates."""
    shot, out = _fresh(baked, tmp_path)
    layer = Sdf.Layer.FindOrOpen(str(out))
    found = []
    for k in range(4):
        for tile in layer.GetPrimAtPath(f"/LayeredGround/Layer_{k:03d}").nameChildren:
            p = tile.path.AppendProperty("primvars:displayOpacity")
            times = layer.ListTimeSamplesForPath(p)
            for i, t in enumerate(times[:-1]):
                if times[i + 1] == t + 1 and ((i == 0) if which == "rest-key" else (i > 0 and times[i - 1] < t - 1)):
                    found.append((t, p))
    assert found, f"the bake keys no tile's opacity at a frame for a change at the next ({which})"
    t_edit, pick = min(found)
    F = int(t_edit)
    value = np.asarray(layer.QueryTimeSample(pick, F), np.float32).copy()
    del layer
    value[:4] = 0.5
    edits = Sdf.Layer.CreateNew(str(tmp_path / "edits.usda"))
    a = Sdf.AttributeSpec(Sdf.CreatePrimInLayer(edits, pick.GetPrimPath()), pick.name, Sdf.ValueTypeNames.FloatArray)
    edits.SetTimeSample(a.path, F, Vt.FloatArray.FromNumpy(value))
    edits.Save()
    assert main(["bake", str(shot), str(out), *GRID, "--edits", edits.realPath]) == 0
    assert main(["validate", str(out)]) == 0
    st0, st1 = Usd.Stage.Open(str(baked / "orig.usdc")), Usd.Stage.Open(str(out))
    for t in range(1, F):
        for prim in Usd.PrimRange(st0.GetPrimAtPath("/LayeredGround")):
            for attr in prim.GetAttributes():
                x, y = attr.Get(t), st1.GetPrimAtPath(prim.GetPath()).GetAttribute(attr.GetName()).Get(t)
                assert (x is None) == (y is None) and (x is None or np.array_equal(np.asarray(x), np.asarray(y))), \
                    (str(attr.GetPath()), t)
    got = np.asarray(st1.GetAttributeAtPath(pick).Get(F))
    assert np.array_equal(got[:4], np.full(4, np.float32(128 / 255)))  # 0.5 as a bake stores it


def test_settling_acts_around_the_tiles_an_edit_changes_from_then_on():
    """An edit in a settling bake makes its tiles, and those within settling's reach of
    them, tiles settling acts on (as a collider's rules window does); none without settling."""
    from types import SimpleNamespace

    from usd_layered_ground.core import settle
    from usd_layered_ground.core.edits import FrameEdits
    from usd_layered_ground.core.grid import Grid
    from usd_layered_ground.core.state import GroundState
    from usd_layered_ground.baking.with_edits import Rebake

    g = Grid(x0=0.0, y0=0.0, du=0.05, dv=0.05, nu=64, nv=64, layers=4, spacing=0.05, tile=8)
    sand_rp = SimpleNamespace(settle_rate=12.0, repose_angle=34.0)
    reach = settle.settle_reach(g, sand_rp)
    assert 0 < reach < g.tile
    h = np.zeros((9, 9))
    h[4, 4] = 0.1
    for rp, want in ((sand_rp, {(r, c) for r in (3, 4, 5) for c in (2, 3, 4)}),
                     (SimpleNamespace(settle_rate=0.0, repose_angle=34.0), set())):
        state = GroundState(g, np.zeros((65, 65)))
        run = SimpleNamespace(locked=np.zeros((65, 65), bool), windows={}, active=set())
        rebake = Rebake.__new__(Rebake)
        rebake.edits = SimpleNamespace(frames={5.0: FrameEdits(heights={(4, 3): h})})
        assert rebake.apply(SimpleNamespace(state=state, run=run), 5.0, rp)
        assert run.active == want
        assert state.displacement[36, 28] == 0.1


def test_counts_of_one_are_singular_in_the_edits_bake_and_info_lines(baked, tmp_path, capsys):
    shot, out = _fresh(baked, tmp_path)
    path = "/LayeredGround/Layer_000/Tile_004_000"  # far from both balls
    st = Usd.Stage.Open(str(out))
    pts = np.asarray(st.GetPrimAtPath(path).GetAttribute("points").Get(F), np.float32)
    del st
    pts = pts.copy()
    pts[40, 2] += 0.01  # one vertex raised
    layer = Sdf.Layer.CreateNew(str(tmp_path / "one.usda"))
    a = Sdf.AttributeSpec(Sdf.CreatePrimInLayer(layer, path), "points", Sdf.ValueTypeNames.Point3fArray)
    layer.SetTimeSample(a.path, F, Vt.Vec3fArray.FromNumpy(pts))
    layer.Save()
    assert main(["edits", str(out), layer.realPath]) == 0
    text = capsys.readouterr().out
    assert f"{path}.points  frame {F}  1 vertex, height +0.01" in text, text
    assert text.splitlines()[-1].startswith("@") and ": 1 edit at 1 frame, the first at frame 9" in text, text
    # a one-layer bake of one frame
    one = tmp_path / "one.usdc"
    assert main(["bake", str(shot), str(one), "--cell-size", "0.05", "--layer-count", "1", "--tile-size", "8",
                 "--frames", "1:1"]) == 0
    err = capsys.readouterr().err
    assert ", 1 layer " in err and "1 layers" not in err, err
    assert "usdlayer: wrote @" in err and ": 1 frame, " in err, err
    assert main(["info", str(one)]) == 0
    assert "frames: 1:1 (1 frame)" in capsys.readouterr().out
    from usd_layered_ground.words import count

    assert [count(n, "vertex", "vertices") for n in (0, 1, 2)] == ["0 vertices", "1 vertex", "2 vertices"]
    assert count(1, "collider") == "1 collider" and count(3, "collider") == "3 colliders"
