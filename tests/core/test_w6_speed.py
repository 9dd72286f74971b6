"""What makes a walking, skinned character cheap to collide is exact: the
scanline of a sealed mesh counts only the triangles that reach below the
highest test point, and answers as the full count does, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from usd_layered_ground.core import caps as K
from usd_layered_ground.core import mesh as M
from usd_layered_ground.core.collision import columns_winding
from usd_layered_ground.core.shapes import MeshShape, Topology


def _columns(rng, lo, hi, cell=0.01, nk=6, top=None):
    xs = np.arange(lo[0] - cell, hi[0] + cell, cell) + rng.uniform(0, cell)
    ys = np.arange(lo[1] - cell, hi[1] + cell, cell) + rng.uniform(0, cell)
    top = rng.uniform(lo[2], hi[2]) if top is None else top
    wave = 0.3 * cell * np.sin(37 * xs)[None, :] * np.cos(23 * ys)[:, None]
    heights = top + wave[None] - cell * np.arange(nk)[:, None, None]
    return xs, ys, heights


def _closed_meshes(rng):
    ico = trimesh.creation.icosphere(subdivisions=3, radius=0.12)
    v = ico.vertices * [1.0, 0.7, 1.6] + rng.normal(0, 0.004, ico.vertices.shape)
    yield v, ico.faces
    tor = trimesh.creation.torus(major_radius=0.1, minor_radius=0.035, major_sections=40, minor_sections=16)
    yield tor.vertices @ trimesh.transformations.rotation_matrix(0.6, [1, 0.3, 0])[:3, :3].T, tor.faces
    inward = ico.faces[:, ::-1]  # wound inward: a winding number of -1 inside
    yield ico.vertices, inward
    # two shells, one inside the other: winding numbers of 2
    yield np.vstack([ico.vertices, 0.5 * ico.vertices]), np.vstack([ico.faces, ico.faces + len(ico.vertices)])


@pytest.mark.parametrize("seed", range(4))
def test_sealed_scanline_is_the_full_one(seed):
    rng = np.random.default_rng(seed)
    for v, f in _closed_meshes(rng):
        tris = v[f]
        lo, hi = v.min(axis=0), v.max(axis=0)
        for top in (lo[2] + 0.01, 0.5 * (lo[2] + hi[2]), hi[2] + 0.02, lo[2] - 0.02):
            xs, ys, heights = _columns(rng, lo, hi, top=top)
            full = columns_winding(tris, xs, ys, heights)
            assert np.array_equal(columns_winding(tris, xs, ys, heights, sealed=True), full)
        assert full.dtype == np.int32


def test_sealed_scanline_with_grid_aligned_vertices():
    """Vertices on the columns' lattice (the nudge keeps the columns off them)."""
    box = trimesh.creation.box(extents=(0.2, 0.1, 0.3))
    sub = box.subdivide().subdivide()
    rng = np.random.default_rng(7)
    xs = np.arange(-0.12, 0.121, 0.01)
    ys = np.arange(-0.07, 0.071, 0.01)
    for top in (-0.1, 0.0, 0.05, 0.2):
        heights = np.broadcast_to(top - 0.01 * np.arange(5)[:, None, None], (5, len(ys), len(xs))).copy()
        heights += rng.uniform(0, 0.001, heights.shape)
        tris = sub.vertices[sub.faces]
        full = columns_winding(tris, xs, ys, heights)
        assert np.array_equal(columns_winding(tris, xs, ys, heights, sealed=True), full)
        assert full.max() == (top < 0.15)


def test_open_mesh_with_caps_is_sealed():
    """An open mesh and the caps over its boundary: their edges cancel, so the
    scanline may count from below."""
    ico = trimesh.creation.icosphere(subdivisions=3, radius=0.12)
    c = ico.triangles_center
    cut = (np.linalg.norm(c - [0, 0, -0.12], axis=1) < 0.05) | (np.linalg.norm(c - [0.12, 0, 0], axis=1) < 0.04)
    f = ico.faces[~cut]
    f[::5] = f[::5, ::-1]  # some faces badly wound: seams in the boundary
    caps = K.cap_boundary(ico.vertices, M.mesh_boundary(f))
    tris = np.concatenate([ico.vertices[f], caps.tris])
    rng = np.random.default_rng(3)
    for top in (-0.11, -0.05, 0.0, 0.13):
        xs, ys, heights = _columns(rng, ico.vertices.min(axis=0), ico.vertices.max(axis=0), top=top)
        assert np.array_equal(columns_winding(tris, xs, ys, heights, sealed=True),
                              columns_winding(tris, xs, ys, heights))


def test_sealed_only_of_the_triangles_checked():
    """A deforming mesh's topology passed on from a sample where zero-area
    faces were left out was not found on every triangle: the next samples,
    which keep them, are not known sealed."""
    ico = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    v = ico.vertices.copy()
    first = MeshShape(v, ico.faces, deforming=True)
    assert first.sealed and first.topology.whole
    nxt = MeshShape(v * 1.01, ico.faces, topology=first.topology, deforming=True)
    assert nxt.sealed
    folded = v.copy()
    a, b, c = ico.faces[0]
    folded[c] = 0.5 * (folded[a] + folded[b])  # face 0 has zero area: left out
    shape = MeshShape(folded, ico.faces, deforming=True)
    assert shape.degenerate_faces >= 1 and not shape.topology.whole
    later = MeshShape(v, ico.faces, topology=shape.topology, deforming=True)
    assert later.watertight == shape.watertight and not later.sealed
    assert Topology(True, False) == Topology(True, False, whole=False)


@pytest.mark.parametrize("lift", [0.0, 0.06, 0.12, 0.2])
def test_caps_left_out_where_they_cannot_settle_anything(monkeypatch, lift):
    """Where all the caps together add less than 0.45 to the winding number,
    the open path answers by the scanline's integer: the same answers as
    summing the caps there, whatever the body's height over the layers."""
    from tests.core.test_open_mesh import _carved, _grid, _holed_body
    from usd_layered_ground.core import caps as C
    from usd_layered_ground.core.collision import Posed

    v, f = _holed_body()
    v = v * [1.0, 1.0, 1.3] + [0.0, 0.0, lift]
    sh = MeshShape(v, f, deforming=True)
    posed = Posed("body", sh, np.eye(4), v)
    g, fh = _grid()
    settled = []
    real = C._settled
    monkeypatch.setattr(C, "_settled", lambda *a: settled.append(len(r := real(*a))) or r)
    got, _ = _carved(g, fh, posed)
    monkeypatch.setattr(C, "_settled", lambda caps, loops, pts, idx: idx[:0])
    every, _ = _carved(g, fh, posed)
    assert np.array_equal(got, every) and got.any()
    assert sum(settled) > 50
