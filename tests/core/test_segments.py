"""Where along short horizontal segments a mesh's inside ends (core/segments.py),
against the analytic answer for a box, dense sampling of libigl's exact winding
number for curved, concave and open meshes, and the kernel's own invariants
(sealed, mirrored, asked with other segments or without)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from usd_layered_ground.core import mesh as M
from usd_layered_ground.core import segments as S
from usd_layered_ground.core.scanline import _COLUMN_NUDGE, reaching
from usd_layered_ground.core.shapes import MeshShape

CELL = (0.1, 0.1)


def _box():
    b = trimesh.creation.box(extents=(1.0, 1.0, 1.0))  # [-0.5, 0.5]^3, outward
    return np.asarray(b.vertices, dtype=np.float64), np.asarray(b.faces, dtype=np.int64)


def _segments(rng, n, lo, hi, length):
    p0 = rng.uniform(lo, hi, (n, 3))
    ang = rng.uniform(0, 2 * np.pi, n)
    r = rng.uniform(0, length, n)
    e = np.stack([r * np.cos(ang), r * np.sin(ang), np.zeros(n)], axis=1)
    return p0, e


def _box_answer(p, e):
    """The exact answer for the box [-0.5, 0.5]^2 x [-0.5, 0.5): the interval of
    s inside, clipped to [0, 1]; its top (a point at the box's top height is
    above it, as columns_winding has it: a crossing at the point's height is not above)."""
    lo, hi = np.zeros(len(p)), np.ones(len(p))
    for d in range(2):
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-0.5 - p[:, d]) / e[:, d], (0.5 - p[:, d]) / e[:, d]
        flat = e[:, d] == 0
        inside = np.abs(p[:, d]) < 0.5
        lo = np.maximum(lo, np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2)))
        hi = np.minimum(hi, np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2)))
    ok = (lo <= hi) & (p[:, 2] >= -0.5) & (p[:, 2] < 0.5)
    return np.where(ok, hi, -np.inf)


def _nudge(p0):
    p = p0.copy()
    p[:, 0] += _COLUMN_NUDGE[0] * CELL[0]
    p[:, 1] += _COLUMN_NUDGE[1] * CELL[1]
    return p


def _sampled(p, e, inside_at, samples=2000):
    """The slow oracle: the largest of ``samples`` evenly spaced s where ``inside_at`` (points) holds."""
    s = np.linspace(0.0, 1.0, samples)
    pts = (p[:, None, :] + s[None, :, None] * e[:, None, :]).reshape(-1, 3)
    ins = inside_at(pts).reshape(len(p), samples)
    return np.where(ins.any(axis=1), np.where(ins, s[None, :], -np.inf).max(axis=1), -np.inf)


def test_box_matches_the_analytic_answer_on_and_off_the_lattice():
    v, f = _box()
    tris = v[f]
    rng = np.random.default_rng(1)
    p0, e = _segments(rng, 3000, -0.8, 0.8, 0.13)
    # starts on the grid's vertices, on the box's faces and edges, at its top and bottom heights
    k = np.arange(1000)
    p0[k, :2] = np.round(p0[k, :2] / CELL[0]) * CELL[0]
    p0[k[::3], 2] = rng.choice([-0.5, 0.5, 0.0, 0.25], len(k[::3]))
    e[k[::2], 1] = 0.0  # along the grid lines
    m = np.arange(1000, 3000)  # the others across the sides, near them
    side = rng.integers(0, 2, len(m))
    p0[m, side] = rng.choice([-0.5, 0.5], len(m)) + rng.uniform(-0.06, 0.06, len(m)) - 0.5 * e[m, side]
    got = S.last_inside(tris, p0, e, cell=CELL)
    want = _box_answer(_nudge(p0), e)
    assert np.isfinite(want).sum() > 800 and (want == 1).sum() > 100
    assert ((want > 0) & (want < 1)).sum() > 120
    assert np.array_equal(np.isfinite(got), np.isfinite(want))
    fin = np.isfinite(want)
    assert np.abs(got[fin] - want[fin]).max() < 1e-12


def test_through_an_edge_and_a_vertex_exactly_one_triangle_is_crossed():
    """walk, not nudged: rays and segments exactly through the box's face
    diagonals (edges two triangles share) and its corners."""
    v, f = _box()
    tris = v[f]
    p = np.array([[-0.3, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -0.5], [-0.7, 0.5, -0.5],
                  [-0.7, -0.5, 0.0], [0.2, 0.2, 0.2]])
    e = np.array([[1.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.8, 0.0, 0.0], [1.0, 0.0, 0.0],
                  [1.0, 0.0, 0.0], [0.25, -0.25, 0.0]])
    w = S.walk(tris, p, e)
    # the centre's ray goes through the top and bottom diagonals: once each
    assert w.start.tolist() == [1, 1, 1, 0, 0, 1]
    # out through a face's diagonal; through the vertical edge of two sides at s = 1;
    # the line at the bottom height is inside (moved up), out through a side; along
    # the edge where the bottom meets the side y = +0.5 it is outside (moved up, then
    # to the left of its direction: +y), along the side y = -0.5 inside, entering
    # through the vertical edge there
    assert np.bincount(w.seg, minlength=len(p)).tolist() == [1, 1, 1, 0, 1, 0]
    assert w.delta.tolist() == [-1, -1, -1, 1]
    got = S._answer(w, 1)
    assert np.allclose(got[[0, 2]], [0.8, 0.625], rtol=0, atol=1e-15)
    assert got[1] == 1.0 and got[3] == -np.inf and got[4] == 1.0 and got[5] == 1.0
    assert np.allclose(w.s[3], 0.2, rtol=0, atol=1e-15)


def test_icosphere_matches_dense_exact_winding_numbers():
    ico = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces, dtype=np.int64)
    rng = np.random.default_rng(2)
    # segments that cross the sphere's boundary: their middles near radius 0.5
    d = rng.normal(size=(150, 3))
    mid = 0.5 * d / np.linalg.norm(d, axis=1)[:, None] * rng.uniform(0.97, 1.03, (150, 1))
    _, e = _segments(rng, 150, 0, 0, 0.13)
    p0 = mid - 0.5 * e
    got = S.last_inside(v[f], p0, e, cell=CELL)
    want = _sampled(_nudge(p0), e, lambda q: M.exact_winding_numbers(q, v, f) > 0.5)
    assert ((want > 0.01) & (want < 0.99)).sum() > 30
    assert np.array_equal(np.isfinite(got), np.isfinite(want))
    fin = np.isfinite(want)
    assert np.all(got[fin] >= want[fin]) and np.all(got[fin] - want[fin] <= 1 / 1999 + 1e-12)


def test_torus_in_out_in_out_answers_the_last_inside():
    tor = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3, major_sections=64, minor_sections=32)
    v, f = np.asarray(tor.vertices), np.asarray(tor.faces, dtype=np.int64)
    assert tor.is_watertight and tor.volume > 0
    # along x at the tube's mid-height: inside, out across the hole, in, and out again
    p0 = np.array([[-1.2, 0.01, 0.0], [-1.2, 0.01, 0.0], [-1.5, 0.02, 0.1], [0.0, -1.5, 0.0]])
    e = np.array([[2.7, 0.0, 0.0], [1.6, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 0.15, 0.0]])
    got = S.last_inside(v[f], p0, e)
    want = _sampled(p0, e, lambda q: M.exact_winding_numbers(q, v, f) > 0.5, samples=4000)
    assert np.array_equal(np.isfinite(got), np.isfinite(want))
    fin = np.isfinite(want)
    assert np.all(got[fin] >= want[fin]) and np.all(got[fin] - want[fin] <= 1 / 3999 + 1e-12)
    assert 0.9 < got[0] < 0.95  # the second tube's far side, x about 1.3
    assert 0.28 < got[1] < 0.34  # the first tube's inner side, x about -0.7: the second not reached
    assert got[3] == -np.inf


def _walker_like():
    """A closed mesh of two shells, one of them concave: a torus and a box beside it."""
    tor = trimesh.creation.torus(major_radius=0.4, minor_radius=0.15, major_sections=48, minor_sections=24)
    box = trimesh.creation.box(extents=(0.3, 0.3, 0.6))
    box.apply_translation([0.9, 0.0, 0.0])
    v = np.vstack([tor.vertices, box.vertices])
    f = np.vstack([tor.faces, box.faces + len(tor.vertices)])
    return np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)


def test_sealed_with_reaching_is_the_same_bits():
    v, f = _walker_like()
    rng = np.random.default_rng(3)
    p0, e = _segments(rng, 2000, -0.7, 1.2, 0.13)
    p0[:, 2] = rng.uniform(-0.35, -0.05, len(p0))
    full = S.last_inside(v[f], p0, e, cell=CELL)
    low = f[reaching(v, f, float(p0[:, 2].max()))]
    assert len(low) < 0.8 * len(f)
    sealed = S.last_inside(v[low], p0, e, cell=CELL, sealed=True)
    assert np.isfinite(full).sum() > 100
    assert full.tobytes() == sealed.tobytes()


def test_mirrored_mesh_with_sign_minus_one_is_the_same():
    v, f = _walker_like()
    rng = np.random.default_rng(4)
    p0, e = _segments(rng, 2000, -0.7, 1.2, 0.13)
    p0[:, 2] = rng.uniform(-0.35, 0.35, len(p0))
    want = S.last_inside(v[f], p0, e, cell=CELL)
    # wound inward (the faces turned): the winding number is -1 inside
    turned = S.last_inside(v[f[:, ::-1]], p0, e, cell=CELL, sign=-1)
    assert np.array_equal(np.isfinite(turned), np.isfinite(want))
    assert np.allclose(turned, want, rtol=0, atol=1e-12)
    # a mirroring pose (x -> -x) winds it inward too
    m = np.array([-1.0, 1.0, 1.0])
    mirrored = S.last_inside((v * m)[f], p0 * m, e * m, cell=CELL, sign=-1)
    fin = np.isfinite(want)
    assert np.array_equal(np.isfinite(mirrored), fin) and np.isfinite(want).sum() > 150
    assert np.abs(mirrored[fin] - want[fin]).max() < 1e-4  # the nudge goes +x in both


def test_an_answer_does_not_depend_on_the_other_segments_asked():
    v, f = _walker_like()
    rng = np.random.default_rng(5)
    p0, e = _segments(rng, 3000, -0.7, 1.2, 0.13)
    p0[:, 2] = rng.uniform(-0.35, 0.35, len(p0))
    for cell in (CELL, None):
        whole = S.last_inside(v[f], p0, e, cell=cell)
        for pick in (rng.choice(len(p0), 37, replace=False), rng.permutation(len(p0))[:1500], np.array([7])):
            part = S.last_inside(v[f], p0[pick], e[pick], cell=cell)
            assert part.tobytes() == whole[pick].tobytes()


def test_memory_is_chunked_with_the_same_answer(monkeypatch):
    v, f = _walker_like()
    rng = np.random.default_rng(6)
    p0, e = _segments(rng, 500, -0.7, 1.2, 0.13)
    whole = S.last_inside(v[f], p0, e, cell=CELL)
    monkeypatch.setattr(S, "_PAIR_CHUNK", 64)
    assert S.last_inside(v[f], p0, e, cell=CELL).tobytes() == whole.tobytes()


def _open_box():
    v, f = _box()
    c = v[f].mean(axis=1)
    return v, f[c[:, 2] < 0.49]  # the top face's two triangles removed


@pytest.mark.parametrize("mirror", [False, True])
def test_open_box_matches_dense_exact_winding_numbers(mirror):
    v, f = _open_box()
    sh = MeshShape(v, f)
    assert not sh.watertight
    to_ground = np.diag([-1.0, 1.0, 1.0, 1.0]) if mirror else np.eye(4)
    gv = v * to_ground.diagonal()[:3]
    rng = np.random.default_rng(7)
    p0, e = _segments(rng, 400, -0.7, 0.7, 0.25)
    p0[:, 2] = np.where(np.arange(400) % 2, rng.uniform(0.3, 0.6, 400), rng.uniform(-0.45, 0.0, 400))
    side = rng.integers(0, 2, 400)  # across the sides, near them
    k = np.arange(400)
    p0[k, side] = rng.choice([-0.5, 0.5], 400) + rng.uniform(-0.1, 0.1, 400) - 0.5 * e[k, side]
    got = S.open_last_inside(sh, gv, to_ground, p0, e, cell=CELL)

    def inside(q):
        w = M.exact_winding_numbers(q, gv, sh.triangles) * (-1 if mirror else 1)
        local = q * to_ground.diagonal()[:3]
        return (w > 0.5) & np.all((local >= -0.5) & (local <= 0.5), axis=1)

    want = _sampled(_nudge(p0), e, inside, samples=400)
    fin = np.isfinite(want)
    near = p0[:, 2] > 0.3  # by the opening: the winding number passes one half smoothly
    assert (fin & near).sum() > 40 and (fin & ~near).sum() > 40
    assert ((want > 0.05) & (want < 0.95) & near).sum() > 12
    assert np.array_equal(np.isfinite(got), fin)
    err = np.abs(got[fin] - want[fin])
    assert err[~near[fin]].max() <= 1 / 399 + 1e-9  # far from it: the exact crossing
    assert err.max() <= 1 / (S._SAMPLES - 1) + 1 / 399  # near it: the step the samples leave
