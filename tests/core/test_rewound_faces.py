"""Faces wound against the rest of their surface are turned before the inside
test: each orientable patch takes the winding most of its faces have (on a
tie, its first face's), so a production body with flipped faces collides as
the same body wound right, bit for bit."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh

from usd_layered_ground.core import mesh as M
from usd_layered_ground.core.collision import Posed, collide
from usd_layered_ground.core.grid import Grid
from usd_layered_ground.core.shapes import MeshShape, warn_mesh_quality


def _ico():
    ico = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    return np.asarray(ico.vertices, dtype=np.float64), np.asarray(ico.faces, dtype=np.int64)


def _flip(f, share, seed=3):
    rng = np.random.default_rng(seed)
    pick = rng.random(len(f)) < share
    bad = f.copy()
    bad[pick] = bad[pick, ::-1]
    return bad, pick


def test_a_tenth_of_the_faces_flipped_are_found_and_turned_back():
    v, f = _ico()
    bad, pick = _flip(f, 0.1)
    assert 0 < pick.sum() < len(f) // 5
    assert np.array_equal(M.rewound_faces(bad), pick)
    shape = MeshShape(v, bad)
    assert shape.rewound_faces == pick.sum()
    assert np.array_equal(shape.triangles, f)  # the very rows of the body wound right
    assert shape.watertight and shape.sealed and not shape.flipped


def test_a_patch_takes_the_winding_most_of_its_faces_have():
    v, f = _ico()
    bad, pick = _flip(f, 0.7)  # most faces now face in: the minority is turned to match them
    assert np.array_equal(M.rewound_faces(bad), ~pick)
    shape = MeshShape(v, bad)
    # wound in throughout, then turned out whole as any inward closed mesh is
    assert shape.flipped and shape.watertight
    assert np.array_equal(shape.triangles, f)


def test_on_a_tie_the_patch_keeps_its_first_faces_winding():
    # two triangles across the edge (1, 2), both traversing it from 1 to 2
    tris = np.array([[0, 1, 2], [3, 1, 2]])
    assert M.rewound_faces(tris).tolist() == [False, True]
    assert M.rewound_faces(tris[::-1]).tolist() == [False, True]


def test_consistently_wound_meshes_are_left_as_they_are():
    v, f = _ico()
    assert M.rewound_faces(f) is None
    assert M.rewound_faces(f[:, ::-1]) is None  # wound in, but consistently: the closed mesh's own rule
    open_bowl = f[np.asarray(trimesh.Trimesh(v, f).triangles_center)[:, 2] < 0.02]
    assert M.rewound_faces(open_bowl) is None
    assert MeshShape(v, open_bowl).rewound_faces == 0


def test_separate_patches_each_take_their_own_majority():
    v, f = _ico()
    a, pa = _flip(f, 0.2, seed=1)
    b, pb = _flip(f, 0.8, seed=2)
    both = np.vstack([a, b + len(v)])
    assert np.array_equal(M.rewound_faces(both), np.concatenate([pa, ~pb]))


def test_a_deforming_mesh_turns_the_same_faces_at_every_sample():
    v, f = _ico()
    bad, pick = _flip(f, 0.1)
    first = MeshShape(v, bad, deforming=True)
    later = MeshShape(v * [1.2, 0.9, 1.0] + [0.01, 0, 0], bad, deforming=True, topology=first.topology)
    assert later.rewound_faces == pick.sum()
    assert np.array_equal(later.triangles, f)


def test_a_flipped_body_carves_as_the_body_wound_right():
    v, f = _ico()
    bad, _ = _flip(f, 0.1)
    g = Grid(-0.15, -0.15, 0.01, 0.01, 30, 30, 12, 0.01, 16)
    fh = np.full((30, 30), 0.05)
    m = np.eye(4)

    def hits(tris):
        out = np.zeros((g.layers, g.nv, g.nu), dtype=bool)
        shape = MeshShape(v, tris)
        posed = Posed("/Body", shape, m)
        posed.ground_vertices = shape.vertices
        for h in collide(g, fh, posed):
            j0, j1, i0, i1 = h.window
            out[h.layer, j0:j1, i0:i1] |= h.mask
        return out

    right = hits(f)
    assert right.sum() > 500
    assert np.array_equal(hits(bad), right)
    # and both are the sphere's inside, away from its faceted surface
    xs = g.x0 + g.du * (np.arange(g.nu) + 0.5)
    ys = g.y0 + g.dv * (np.arange(g.nv) + 0.5)
    k, j, i = np.nonzero(np.ones_like(right))
    pts = np.stack([xs[i], ys[j], fh[j, i] - g.spacing * k], axis=1)
    r = np.linalg.norm(pts, axis=1)
    sure = np.abs(r - 0.1) > 0.004  # away from the faceted surface (its faces sag 1.5 mm at most)
    inside = r < 0.1
    assert np.array_equal(right.reshape(-1)[sure], inside[sure])


def test_the_warning_says_how_many_faces_were_turned():
    v, f = _ico()
    bad, pick = _flip(f, 0.1)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        warn_mesh_quality(MeshShape(v, bad), "</Body>")
    text = " ".join(str(w.message) for w in seen)
    assert f"{int(pick.sum())} face(s) wound against the rest of their surface" in text
    assert "not a closed" not in text  # turned, it is closed


@pytest.mark.parametrize("n", [1, 2])
def test_a_body_as_production_bodies_come_keeps_its_holes_only(n):
    """An open body (holes) with flipped faces: after turning, its boundary
    is its holes' rims alone, not a loop around every flipped face."""
    v, f = _ico()
    centres = np.asarray(trimesh.Trimesh(v, f).triangles_center)
    keep = np.ones(len(f), dtype=bool)
    for c in [(0, 0, 0.1), (0.1, 0, 0)][:n]:
        keep &= np.linalg.norm(centres - c, axis=1) > 0.03
    holed = f[keep]
    bad, _ = _flip(holed, 0.1)
    assert M.mesh_boundary(bad).count > 20  # every flipped face its own seam
    shape = MeshShape(v, bad)
    assert shape.boundary.count == n
    assert np.array_equal(shape.triangles, holed)
