"""Rim normals (thesis III.2.3, IV.4).

In every layer a collider crosses, the vertices on the rim of the carved
region and one more ring around it take the inverse of the collider's outward
normal at its point closest to them, so the tunnel's walls shade as the
collider's imprint. Only vertices within 90 degrees of the direction of motion
change; where several colliders claim a vertex, the nearest surface wins.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import fixed
from .motion import ColliderFrame, motion_gate
from .shade import rim_shaded
from .state import GroundState


def rim_vertices_stack(carved: np.ndarray) -> np.ndarray:
    """(layers, nj + 1, ni + 1) bool — rim of the carved faces plus one ring
    around it, in every layer of a stack at once.

    carved : (layers, nj, ni) bool — carved faces of each layer over a window

    The rim is the vertices shared by a carved and an opaque face (IV.4); the
    extra ring is the opaque vertices next to the rim (Fig. 29).
    """
    nk, nj, ni = carved.shape
    # Each vertex touches the 2 x 2 faces around it: faces padded by one of
    # neither kind, then OR-ed over rows and over columns (separably: 40 %
    # faster than the four shifted ORs of each kind).
    faces = np.zeros((2, nk, nj + 2, ni + 2), dtype=bool)
    faces[0, :, 1:-1, 1:-1] = carved
    faces[1, :, 1:-1, 1:-1] = ~carved
    rows = faces[:, :, :-1] | faces[:, :, 1:]
    touch = rows[..., :-1] | rows[..., 1:]
    touch_carved = touch[0]
    rim = touch_carved & touch[1]
    # 3 x 3 dilation of each layer's rim, separably, over a rim padded by one
    pad = np.zeros((nk, nj + 3, ni + 3), dtype=bool)
    pad[:, 1:-1, 1:-1] = rim
    grown = pad[:, :-2] | pad[:, 1:-1] | pad[:, 2:]
    grown = grown[..., :-2] | grown[..., 1:-1] | grown[..., 2:]
    return rim | (grown & ~touch_carved)


class RimProposal(NamedTuple):
    """The rim normals one collider asks for: N vertices, any layers."""

    layer: np.ndarray  #: (N,) int64 — layer of each vertex
    vj: np.ndarray  #: (N,) int64 — vertex row
    vi: np.ndarray  #: (N,) int64 — vertex column
    normals: np.ndarray  #: (N, 3) float64 — unit normal, ground frame, facing the collider
    distance: np.ndarray  #: (N,) float64 — vertex to the collider's closest point: the nearest wins


def propose_rim_normals(state: GroundState, cf: ColliderFrame) -> RimProposal | None:
    """Rim normals one collider asks for, every crossed layer at once, or None.

    Every layer the collider hit this frame, over its bound grown by two
    faces: the vertices of :func:`rim_vertices_stack` that
    :func:`~.motion.motion_gate` lets change, each with the inverse of the
    collider's outward normal at its point closest to the vertex.
    """
    g = state.grid
    vwin = cf.window(g, grow=2)
    if vwin is None:
        return None
    j0, j1, i0, i1 = vwin
    ks = np.array(sorted({h.layer for h in cf.hits}), dtype=np.int64)
    if len(ks) == 0:
        return None
    # Every crossed layer at once: (layers, faces j, faces i).
    k0, k1 = int(ks[0]), int(ks[-1]) + 1  # (consecutive layers, the usual case: a view, not a gather)
    carved = (state.opacity[k0:k1, j0:j1 - 1, i0:i1 - 1] if k1 - k0 == len(ks)
              else state.opacity[ks, j0:j1 - 1, i0:i1 - 1]) == 0
    sel = rim_vertices_stack(carved)
    # Vertices on the window's own border may border faces outside it.
    if j0 > 0:
        sel[:, 0, :] = False
    if j1 < g.nv + 1:
        sel[:, -1, :] = False
    if i0 > 0:
        sel[:, :, 0] = False
    if i1 < g.nu + 1:
        sel[:, :, -1] = False
    kk, vj, vi = np.unravel_index(np.flatnonzero(sel), sel.shape)  # 3x faster than np.nonzero in 3-d
    if len(kk) == 0:
        return None
    vj, vi, layer = vj + j0, vi + i0, ks[kk]
    h = state.rest[vj, vi] - layer * g.spacing
    top = layer == 0
    h[top] += state.displacement[vj[top], vi[top]]
    pos = np.stack([g.vertex_x[vi], g.vertex_y[vj], h], axis=1)
    if state.outline is not None:  # (outline 'contour': where the vertices are, core.outline)
        pos[:, :2] += state.outline.get(layer, vj, vi)[:, :2]
    keep = motion_gate(pos, cf.centre, cf.velocity)
    if not keep.any():
        return None
    if not keep.all():  # (the kept rows found once, not once per array)
        at = np.flatnonzero(keep)
        layer, vj, vi, pos = layer[at], vj[at], vi[at], np.take(pos, at, axis=0)
    # One closest-point query for every layer's rim at once.
    near = cf.posed.shape.closest(cf.posed.to_local_points(pos))
    q = fixed.affine(near.points, cf.posed.to_ground)
    dist = fixed.norm(q - pos)
    normals = 0.0 - cf.posed.normals_to_ground(near.normals)  # the inverse faces the collider
    return RimProposal(layer, vj, vi, normals, dist)


def apply_rim_normals(state: GroundState, frames: list[ColliderFrame], locked: np.ndarray) -> int:
    """Turn rim normals toward the colliders in every layer they cross.

    Where several colliders claim a vertex, the one whose surface is nearest
    wins (ties: the first prim path in name order), whatever their order.
    """
    props = [got for cf in sorted(frames, key=lambda f: f.name)
             if (got := propose_rim_normals(state, cf)) is not None]
    if not props:
        return 0
    if len(props) == 1:
        layer, vj, vi, n, d = props[0]
    else:
        layer, vj, vi, n, d = (np.concatenate(x) for x in zip(*props))  # field by field
        g = state.grid
        key = (layer * (g.nv + 1) + vj) * (g.nu + 1) + vi
        # stable sort by (vertex, distance): the first of each vertex is the nearest,
        # and between equals the earlier collider in name order
        order = np.lexsort((d, key))
        _, first = np.unique(key[order], return_index=True)
        pick = order[first]
        layer, vj, vi, n = layer[pick], vj[pick], vi[pick], n[pick]
    if state.outline is not None:  # outline 'contour': none facing an uncarved face away (core.shade)
        n = rim_shaded(state, layer, vj, vi, n)
    top = layer == 0
    locked[vj[top], vi[top]] = True
    return state.set_normals_many(layer, vj, vi, n)
