"""The thesis's interaction rules, checked on bakes of the sample shots and on
small hand-built stages: rim normals, motion gating, symmetry, the bulge,
monotonic carving, several colliders, and mass balance."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd

from scipy import ndimage

from usd_layered_ground.core.motion import ANGLED, DOWNWARD, LATERAL, NONE, UPWARD, classify
from usd_layered_ground.core.rim import rim_vertices_stack
from samples import authoring as A

from ..conftest import SAMPLES, read_layer, run_bake


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """Bake a sample once per module: name -> (stage, report)."""
    cache = {}

    def get(name, **params):
        key = (name, tuple(sorted(params.items())))
        if key not in cache:
            out = tmp_path_factory.mktemp(name) / "out.usdc"
            report = run_bake(SAMPLES / f"{name}.usda", out, **params)
            cache[key] = (Usd.Stage.Open(str(out)), report)
        return cache[key]
    return get


def test_classify_motion_cases():
    c = 0.01
    assert classify(np.zeros(3), c, downward_angle=45) == NONE
    assert classify(np.array([0, 0, -1.0]), c, downward_angle=45) == DOWNWARD
    assert classify(np.array([1.0, 0, -0.9]), c, downward_angle=45) == ANGLED  # 42 degrees
    assert classify(np.array([1.0, 0, -0.1]), c, downward_angle=45) == LATERAL
    assert classify(np.array([0.1, 0, 1.0]), c, downward_angle=45) == UPWARD
    assert classify(np.array([1.0, 0, -1.2]), c, downward_angle=60) == ANGLED  # the band moves
    with pytest.raises(ValueError, match="not finite"):
        classify(np.array([np.nan, 0, 0]), c, downward_angle=45)


def rim_vertices(carved: np.ndarray) -> np.ndarray:
    """The rim of one layer's carved faces plus one ring around it, the obvious
    way: the vertices shared by a carved and an opaque face, and the opaque
    vertices next to them (IV.4, Fig. 29)."""
    nj, ni = carved.shape

    def touch(faces):
        v = np.zeros((nj + 1, ni + 1), dtype=bool)
        for a in (0, 1):
            for b in (0, 1):
                v[a:a + nj, b:b + ni] |= faces
        return v
    rim = touch(carved) & touch(~carved)
    return rim | (ndimage.binary_dilation(rim, structure=np.ones((3, 3), bool)) & ~touch(carved))


def test_rim_vertices_by_hand():
    carved = np.zeros((4, 4), dtype=bool)
    carved[1:3, 1:3] = True  # a 2 x 2 hole: vertices 1..3 x 1..3, centre (2, 2) inside
    sel = rim_vertices_stack(carved[None])[0]
    assert np.array_equal(sel, rim_vertices(carved))
    assert not sel[2, 2], "a vertex of carved faces only is not on the rim"
    assert sel[1, 1] and sel[3, 3] and sel[1, 2], "the hole's outline is the rim"
    assert sel[0, 0] and sel[4, 4] and sel[0, 2], "one more ring around the rim"


def test_stacked_rims_equal_one_layer_at_a_time():
    rng = np.random.default_rng(5)
    carved = rng.random((6, 17, 23)) > 0.6
    assert np.array_equal(rim_vertices_stack(carved), np.stack([rim_vertices(c) for c in carved]))


def test_rim_normals_face_the_sphere_and_persist(tmp_path):
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), start=1, end=12)
    A.add_ground(st, "/World/Ground", size=(1.0, 1.0))
    c = np.array([0.013, -0.021, 0.02])
    # The ball rests sunk in the ground, then leaves straight up and away.
    keys = [(t, tuple(c)) for t in range(1, 6)] + [(8, (0.013, -0.021, 0.6)), (12, (0.6, 0.6, 0.6))]
    A.add_sphere(st, "/World/Ball", 0.15, keys)
    st.Save()
    out = tmp_path / "out.usdc"
    report = run_bake(inp, out, cell_size=0.02, layer_spacing=0.02, layer_count=8, tile_size=16)
    g = report.grid
    stage = Usd.Stage.Open(str(out))
    xs, ys = g.vertex_x, g.vertex_y
    checked = 0
    for k in (1, 3, 5):
        _, carved, n5 = read_layer(stage, k, 5.0)
        _, _, n12 = read_layer(stage, k, 12.0)
        rim = rim_vertices(carved)
        jj, ii = np.nonzero(rim)
        p = np.stack([xs[ii], ys[jj], np.full(len(ii), -k * g.spacing)], axis=1)
        expect = (c - p) / np.linalg.norm(c - p, axis=1, keepdims=True)  # minus the sphere's normal
        got = n5[jj, ii]
        assert np.all(np.einsum("ij,ij->i", got, expect) > 1 - 1e-5), f"layer {k}"
        assert np.allclose(np.linalg.norm(got, axis=1), 1, atol=1e-5)
        assert np.array_equal(n12[jj, ii], got), "a tunnel keeps its walls after the collider has gone"
        off = ~rim
        assert np.allclose(n5[off], [0, 0, 1]), "vertices off the rim keep the rest normal"
        checked += len(jj)
    assert checked > 40


def test_lateral_slide_leaves_the_area_behind_untouched(baked):
    stage, report = baked("ball_slide")
    g = report.grid
    xs = g.vertex_x
    for t in (20.0, 30.0, 40.0):
        h0, _, n0 = read_layer(stage, 0, t - 1)
        h1, _, n1 = read_layer(stage, 0, t)
        cx = -0.6 + 1.2 * (t - 1) / 47
        behind = xs < cx - 2 * g.du  # everything behind the ball's centre, with a margin
        assert np.array_equal(h0[:, behind], h1[:, behind]), f"heights behind the ball changed at t={t}"
        assert np.array_equal(n0[:, behind], n1[:, behind]), f"normals behind the ball changed at t={t}"
        ahead = xs > cx
        assert not np.array_equal(h0[:, ahead], h1[:, ahead]), "the front must move"
    assert report.frames[20].cases["/World/Ball"] == LATERAL


def test_vertical_drop_is_mirror_symmetric(baked):
    stage, report = baked("ball_drop")
    h, carved, n = read_layer(stage, 0, 36.0)
    assert carved.any() and (h > 1e-6).any()
    for arr in (h, carved):
        assert np.allclose(arr, arr[:, ::-1], atol=1e-7) and np.allclose(arr, arr[::-1, :], atol=1e-7)
        assert np.allclose(arr, arr.T, atol=1e-7)
    assert np.allclose(n[..., 0], -n[:, ::-1, 0], atol=1e-5)
    _, c5, _ = read_layer(stage, 5, 36.0)
    assert np.array_equal(c5, c5[:, ::-1]) and np.array_equal(c5, c5.T)


def test_bulge_rises_monotonically_before_the_breach(baked):
    stage, report = baked("ball_surface")
    peaks, breach = [], None
    for fr in report.frames:
        h, carved, _ = read_layer(stage, 0, fr.time)
        if carved.any():
            breach = fr.time
            break
        peaks.append(float(np.nanmax(h)))
    assert breach is not None, "the ball must break through"
    rising = [p for p in peaks if p > 1e-9]
    assert len(rising) >= 3, "the top layer bulges before the hole appears"
    assert all(b >= a for a, b in zip(peaks, peaks[1:])), "the bulge never sinks as the ball nears"
    h, carved, _ = read_layer(stage, 0, peaks.index(rising[-1]) + 1.0)
    j, i = np.unravel_index(np.nanargmax(h), h.shape)
    assert abs(j - h.shape[0] // 2) <= 2 and abs(i - h.shape[1] // 2) <= 2, "highest at the centre"
    assert report.frames[int(breach) - 2].cases["/World/Ball"] == UPWARD


def test_carving_never_shrinks(baked):
    stage, report = baked("ball_tunnel")
    prev = None
    for fr in report.frames[::3]:
        now = np.stack([read_layer(stage, k, fr.time)[1] for k in range(0, 16, 3)])
        if prev is not None:
            assert np.all(now[prev]), f"carved faces reappeared at t={fr.time}"
        prev = now


def test_tunnel_holes_at_entry_and_exit_with_ground_between(baked):
    stage, report = baked("ball_tunnel")
    g = report.grid
    _, top, _ = read_layer(stage, 0, 72.0)
    xs = g.x0 + g.du * (np.arange(g.nu) + 0.5)
    row = top[g.nv // 2]
    assert row[(xs > -0.7) & (xs < -0.4)].any(), "a hole where the ball went in"
    assert row[(xs > 0.4) & (xs < 0.7)].any(), "a hole where it came out"
    assert not row[np.abs(xs) < 0.2].any(), "opaque top layer between the holes"
    deep = np.stack([read_layer(stage, k, 72.0)[1][g.nv // 2] for k in range(4, 16)])
    assert deep[:, np.abs(xs) < 0.2].any(), "the tunnel runs under the opaque top"


def test_xing_worm_tunnels_under_the_twig(baked):
    """The inchworm dives before the twig (x = 0.1) and surfaces past it: just
    before the twig the top layer is whole over a carved tunnel, while its
    trail on the surface is carved at both ends."""
    stage, report = baked("xing")
    g = report.grid
    xs = g.x0 + g.du * (np.arange(g.nu) + 0.5)
    j = g.nv // 2
    top = read_layer(stage, 0, 96.0)[1][j]
    under = (xs > -0.05) & (xs < 0.05)
    assert not top[under].any(), "the top layer stands over the tunnel"
    deep = np.stack([read_layer(stage, k, 96.0)[1][j] for k in range(6, 16)])
    assert deep[:, under].any(axis=0).all(), "a tunnel runs under it"
    assert top[(xs > -0.7) & (xs < -0.4)].all() and top[(xs > 0.35) & (xs < 0.6)].all(), "trails"


def test_angled_entry_rises_more_in_front(baked):
    stage, report = baked("ball_angle")
    h, carved, _ = read_layer(stage, 0, 36.0)
    g = report.grid
    j = g.nv // 2
    holes = np.nonzero(carved[j])[0]
    front = h[j, holes.max() + 1: holes.max() + 8]
    behind = h[j, holes.min() - 7: holes.min()]
    assert np.nanmax(front) > 1.5 * np.nanmax(behind) > 0
    assert report.frames[30].cases["/World/Ball"] == ANGLED


def test_slide_leaves_a_rimmed_trail(baked):
    stage, report = baked("ball_slide")
    g = report.grid
    h, carved, _ = read_layer(stage, 0, 48.0)
    for x in (-0.3, 0.0, 0.2):
        i = int(round((x - g.x0) / g.du))
        col_holes = np.nonzero(carved[:, min(i, g.nu - 1)])[0]
        assert len(col_holes) > 5, f"a trail at x={x}"
        left = h[col_holes.min() - 6: col_holes.min(), i]
        right = h[col_holes.max() + 2: col_holes.max() + 8, i]
        assert np.nanmax(left) > 0.005 and np.nanmax(right) > 0.005, f"rims both sides at x={x}"


def test_several_colliders_are_order_independent(tmp_path):
    inp = tmp_path / "in.usda"
    st = A.new_stage(str(inp), start=1, end=10)
    A.add_ground(st, "/World/Ground", size=(1.0, 1.0))
    A.add_sphere(st, "/World/A", 0.12, [(1, (-0.1, 0, 0.2)), (10, (-0.05, 0, 0.03))])
    A.add_sphere(st, "/World/B", 0.1, [(1, (0.15, 0.02, 0.2)), (10, (0.08, 0.02, 0.0))])
    st.Save()
    outs = []
    for order in (["/World/A", "/World/B"], ["/World/B", "/World/A"]):
        out = tmp_path / f"out_{order[0][-1]}.usdc"
        run_bake(inp, out, colliders=order, cell_size=0.02, layer_count=6, tile_size=16)
        outs.append(Usd.Stage.Open(str(out)))
    for t in (5.0, 8.0, 10.0):
        for k in (0, 2):
            a, b = read_layer(outs[0], k, t), read_layer(outs[1], k, t)
            for x, y in zip(a, b):
                assert np.array_equal(x, y), f"layer {k} at t={t} depends on collider order"
    h, carved, _ = read_layer(outs[0], 0, 10.0)
    assert carved.any() and np.nanmax(h) > 0


@pytest.mark.parametrize("name", ["ball_drop", "ball_slide"])
def test_conserve_mode_balances_mass_within_5_percent(baked, name):
    """The sand preset as shipped: conserve mode, 10 % of the carved volume compacted;
    what a rise refilled into an old hole counts as displaced."""
    _, report = baked(name, preset="sand")
    target = 0.9 * report.carved_volume
    assert report.carved_volume > 0
    got = report.displaced_volume + sum(f.refilled_volume_new for f in report.frames)
    assert abs(got - target) / target < 0.05, (target, got)
    _, mud = baked(name)
    assert mud.displaced_volume < 0.5 * mud.carved_volume, "without conserve mode the rim is the preset's own"


def test_mass_balance_reported_per_frame(baked):
    _, report = baked("ball_drop")
    g = report.grid
    total = sum(f.carved_faces_new for f in report.frames) * g.face_area * g.spacing
    assert report.carved_volume == pytest.approx(total)
    vols = [f.displaced_volume_total for f in report.frames]
    assert vols[-1] > 0 and all(b >= a - 1e-12 for a, b in zip(vols, vols[1:]))
