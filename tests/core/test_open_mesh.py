"""The inside test of open and badly wound meshes, against the exact
generalized winding number (libigl's ``winding_number``, itself checked
against the all-pairs numpy sum), on column points many of which lie within
one cell of the surface and of the holes' rims."""

from __future__ import annotations

import warnings

import igl
import numpy as np
import pytest
import trimesh

from usd_layered_ground.core import caps as K
from usd_layered_ground.core import mesh as M
from usd_layered_ground.core.collision import Posed, collide
from usd_layered_ground.core.grid import Grid
from usd_layered_ground.core.shapes import MeshShape, Topology, warn_mesh_quality

R = 0.15  # the body's radius
CELL = 0.01
LAYERS = 30


def _holed_body():
    """An icosphere of radius R with three holes (three boundary loops, one of
    them crossing the layers at the bottom), a separate closed shell poking
    out of it, and a separate open, half-flipped bowl inside it."""
    ico = trimesh.creation.icosphere(subdivisions=3, radius=R)
    c = ico.triangles_center
    cut = np.zeros(len(c), dtype=bool)
    for centre, r in [((0, 0, R), 0.05), ((R, 0, 0), 0.04), ((0.05, -0.03, -R), 0.06)]:
        cut |= np.linalg.norm(c - centre, axis=1) < r
    v, f = [ico.vertices], [ico.faces[~cut]]
    eye = trimesh.creation.icosphere(subdivisions=2, radius=0.04)
    v.append(eye.vertices + [-0.1, 0.1, -0.05])
    f.append(eye.faces + len(ico.vertices))
    bowl = trimesh.creation.icosphere(subdivisions=2, radius=0.06)
    keep = bowl.triangles_center[:, 2] < 0.02
    bf = bowl.faces[keep]
    bf[::3] = bf[::3, ::-1]  # badly wound: a third of its faces face in
    v.append(bowl.vertices + [0.02, 0.0, 0.02])
    f.append(bf + len(ico.vertices) + len(eye.vertices))
    return np.vstack(v), np.vstack(f)


def _grid(heights_wave=0.004):
    n = 36
    g = Grid(-0.18, -0.18, CELL, CELL, n, n, LAYERS, CELL, 16)
    x = g.x0 + g.du * (np.arange(n) + 0.5)
    fh = 0.14 + heights_wave * np.sin(40 * x)[None, :] * np.cos(30 * x)[:, None]
    return g, fh


def _carved(g, fh, posed):
    """(layers, nv, nu) bool of collide's answer, and the face-centre points."""
    got = np.zeros((g.layers, g.nv, g.nu), dtype=bool)
    for h in collide(g, fh, posed):
        j0, j1, i0, i1 = h.window
        got[h.layer, j0:j1, i0:i1] |= h.mask
    xs = g.x0 + g.du * (np.arange(g.nu) + 0.5)
    ys = g.y0 + g.dv * (np.arange(g.nv) + 0.5)
    pts = np.empty((g.layers, g.nv, g.nu, 3))
    pts[..., 0] = xs[None, None, :]
    pts[..., 1] = ys[None, :, None]
    pts[..., 2] = fh[None] - g.spacing * np.arange(g.layers)[:, None, None]
    return got.reshape(-1), pts.reshape(-1, 3)


def _exact_inside(posed, pts):
    """The oracle: the exact winding number of the mesh as posed in the ground
    frame (its sign turned by a mirroring pose) above one half, within the
    shape's local bound (as MeshShape.contains)."""
    local = posed.to_local_points(pts)
    sh = posed.shape
    w = igl.winding_number(posed.ground_vertices, sh.triangles, pts)
    w *= np.sign(np.linalg.det(posed.to_ground[:3, :3]))
    lo, hi = sh.bounds()
    return (w > 0.5) & np.all((local >= lo) & (local <= hi), axis=1), w, local


def _check(posed, g, fh):
    got, pts = _carved(g, fh, posed)
    expect, w, local = _exact_inside(posed, pts)
    # within one cell of the sphere's surface, or of a hole's rim
    shell = np.abs(np.linalg.norm(local, axis=1) - R) < CELL
    assert shell.sum() > 1500 and expect.sum() > 3000
    assert np.count_nonzero(np.abs(w - 0.5) < 0.05) > 20, "no point sits by a hole's rim"
    bad = got != expect
    assert not bad.any(), f"{int(bad.sum())} of {len(got)} faces differ from the exact winding number"
    return pts, local, w


def test_the_libigl_oracle_is_the_all_pairs_sum():
    v, f = _holed_body()
    sh = MeshShape(v, f)
    g, fh = _grid()
    _, pts = _carved(g, fh, Posed("body", sh, np.eye(4), v))
    near = pts[np.abs(np.linalg.norm(pts, axis=1) - R) < CELL][::8]
    assert len(near) > 150
    exact = M.winding_numbers(near, sh.vertices, sh.triangles)
    assert np.allclose(M.exact_winding_numbers(near, sh.vertices, sh.triangles), exact, atol=1e-9)


def test_rigid_open_mesh_carves_where_the_exact_winding_number_is_inside():
    v, f = _holed_body()
    sh = MeshShape(v, f)
    assert not sh.watertight and sh.boundary.count >= 4  # three holes and the bowl's rim
    g, fh = _grid()
    a, c = np.radians(25.0), np.cos(np.radians(25.0))
    rot = np.array([[c, -np.sin(a), 0], [np.sin(a), c, 0], [0, 0, 1.0]])
    for scale in ([1.1, 0.9, 1.0], [1.05, 1.05, -1.05]):  # the second one mirrors
        m = np.eye(4)
        m[:3, :3] = rot @ np.diag(scale)
        m[:3, 3] = [0.01, -0.02, 0.0]
        posed = Posed("body", sh, m, v @ m[:3, :3].T + m[:3, 3])
        _, local, w = _check(posed, g, fh)
    # A rotation, a uniform scale and a mirror keep solid angles: the local
    # frame's winding numbers (those of MeshShape.contains) are the same.
    assert np.allclose(igl.winding_number(v, sh.triangles, local), w, atol=1e-9)


def test_deforming_open_mesh_carves_where_the_exact_winding_number_is_inside():
    v, f = _holed_body()
    first = MeshShape(v, f, deforming=True)
    g, fh = _grid()
    topology = first.topology
    assert topology.boundary is not None
    for n, topo in enumerate([topology, Topology(False, False)]):
        # the boundary passed on, or found again: the same answers
        bent = v * [1.0 + 0.1 * n, 0.95, 1.0] + [0.0, 0.01, 0.02 * n]
        bent[:, 0] += 0.3 * bent[:, 2] ** 2
        sh = MeshShape(bent, f, deforming=True, topology=topo)
        _check(Posed("body", sh, np.eye(4), bent), g, fh)


def test_contains_answers_as_the_exact_winding_number_but_at_the_rims():
    v, f = _holed_body()
    sh = MeshShape(v, f)
    g, fh = _grid()
    _, pts = _carved(g, fh, Posed("body", sh, np.eye(4), v))
    got = sh.contains(pts)
    expect, w, _ = _exact_inside(Posed("body", sh, np.eye(4), v), pts)
    clear = np.abs(w - 0.5) > 0.02  # the fast winding number is within a few thousandths
    assert np.count_nonzero(clear & (np.abs(np.linalg.norm(pts, axis=1) - R) < CELL)) > 1500
    assert np.array_equal(got[clear], expect[clear])
    assert np.count_nonzero(got != expect) <= np.count_nonzero(~clear)


def test_boundary_loops_and_caps_close_the_mesh():
    v, f = _holed_body()
    sphere = f[f.max(axis=1) < 642]  # the icosphere's faces alone: its three holes
    assert M.mesh_boundary(sphere).count == 3
    b = M.mesh_boundary(f)
    assert b.count >= 4  # and the bowl's rim and the seams of its flipped faces
    assert np.all(np.diff(b.loops) >= 0) and len(b.edges) == b.loop_edges(b.count - 1).stop
    assert M.mesh_boundary(trimesh.creation.icosphere(subdivisions=2).faces).count == 0
    caps = K.cap_boundary(v, b)
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.2, 0.2, (400, 3))
    closed = np.concatenate([v[f], caps.tris]).reshape(-1, 3)
    w = M.exact_winding_numbers(p, closed, np.arange(len(closed)).reshape(-1, 3))
    assert np.allclose(w, np.rint(w), atol=1e-9), "mesh and caps together are not closed"
    assert np.abs(w).max() >= 1


def test_the_open_mesh_warning_says_how_without_slower():
    v, f = _holed_body()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warn_mesh_quality(MeshShape(v, f), "</World/Body>")
    text = " ".join(str(c.message) for c in caught)
    # its bowl's faces wound against the bowl are turned first; the body is then open
    assert "</World/Body> has " in text and "wound against the rest of their surface" in text
    assert "</World/Body> is open" in text and "winding number" in text
    assert "slower" not in text
    with warnings.catch_warnings(record=True) as caught:  # the holed sphere alone, wound right: as before
        warnings.simplefilter("always")
        warn_mesh_quality(MeshShape(v, f[:1000]), "</World/Body>")
    assert "is not a closed, consistently wound mesh" in " ".join(str(c.message) for c in caught)


@pytest.mark.parametrize("deforming", [False, True])
def test_closed_meshes_keep_their_paths(deforming, monkeypatch):
    """A watertight mesh never reaches the open path (its answers are the
    reference bakes')."""
    import usd_layered_ground.core.collision as C

    ico = trimesh.creation.icosphere(subdivisions=2, radius=R)
    sh = MeshShape(ico.vertices, ico.faces, deforming=deforming)
    assert sh.watertight
    monkeypatch.setattr(C, "open_columns_inside", lambda *a: pytest.fail("open path taken"))
    g, fh = _grid(0.0)
    got, pts = _carved(g, fh, Posed("ball", sh, np.eye(4), ico.vertices))
    assert got.sum() > 1000


def test_a_mirrored_deforming_closed_mesh_carves_as_the_rigid_one():
    ico = trimesh.creation.icosphere(subdivisions=2, radius=R)
    g, fh = _grid()
    m = np.diag([1.0, -1.0, 1.0, 1.0])
    m[:3, 3] = [0.01, 0.0, -0.01]
    got = [_carved(g, fh, Posed("ball", MeshShape(ico.vertices, ico.faces, deforming=d), m,
                                ico.vertices @ m[:3, :3].T + m[:3, 3]))[0] for d in (False, True)]
    assert got[0].sum() > 3000 and np.array_equal(got[0], got[1])


def _tilted(v):
    """v turned about a tilted axis and rounded to float32, as USD's points are."""
    rot = trimesh.transformations.rotation_matrix(0.7, [1.0, 2.0, 3.0])[:3, :3]
    return (v @ rot.T + [0.3, -0.2, 0.05]).astype(np.float32).astype(np.float64)


def test_a_sheet_is_an_open_mesh_that_encloses_no_volume():
    quad = _tilted(np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]) * 0.2)
    cross = np.concatenate([quad, _tilted(np.array([[0, -1, -1], [0, 1, -1], [0, 1, 1], [0, -1, 1]]) * 0.2)])
    two = np.array([[0, 1, 2], [0, 2, 3]])
    box = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    bowl = trimesh.creation.icosphere(subdivisions=2, radius=R)
    bowl_faces = bowl.faces[bowl.triangles_center[:, 2] < 0.02]
    bent = quad.copy()
    bent[2] += [0, 0, 0.05]  # a card folded along its diagonal: a sliver of inside
    sheets = {"one triangle": (quad, two[:1]), "a quad": (quad, two),
              "two crossed cards": (cross, np.concatenate([two, two + 4]))}
    solids = {"a closed box": (box.vertices, box.faces), "an open box": (box.vertices, box.faces[2:]),
              "a bowl": (bowl.vertices, bowl_faces), "a folded card": (bent, two)}
    for name, (v, f) in {**sheets, **solids}.items():
        assert MeshShape(v, f).sheet == (name in sheets), name


def test_only_a_sheet_reaching_the_layers_is_said_to_cross_the_ground():
    from usd_layered_ground.core.collision import reaches, shaped_nothing

    g, fh = _grid(0.0)  # the top layer's face centres at 0.14, 30 layers of 1 cm below
    tri = np.array([[-0.05, -0.05, 0.0], [0.05, -0.05, 0.0], [0.0, 0.05, 0.02]])
    card = MeshShape(tri, np.array([[0, 1, 2]]))
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))

    def at(shape, z, v=None):
        m = np.eye(4)
        m[2, 3] = z
        return Posed("c", shape, m, None if v is None else v + [0, 0, z])

    through, over = at(card, 0.13), at(card, 0.2)
    assert reaches(g, fh, through) and not reaches(g, fh, over)
    assert collide(g, fh, through) == []  # it reaches the layers, and carves nothing

    def said(*poses):
        return shaped_nothing("/C", "/G", "1:3", g, fh, enumerate(poses, start=1))

    assert said(over, through).startswith("collider </C> crossed the ground </G> (first at time 2 of "
                                          "frames 1:3) but has no inside")
    assert "give it thickness or close it" in said(over, through)
    assert said(over, over) == ("collider </C> never touched the ground </G> over frames 1:3; "
                                "it leaves the ground untouched")
    far_box = at(MeshShape(box.vertices, box.faces), 0.5)
    assert said(far_box, far_box).startswith("collider </C> never touched")
