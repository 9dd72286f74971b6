"""Top-layer displacement (thesis III.2.4, III.2.5, IV.5.3, IV.6).

- Rings grown around the top layer's contact region are lifted by their
  translation heights, scaled by the penetration depth (IV.6.1), smoothed by
  the adaptive filter (III.2.5) and gated by the motion case (IV.6).
- Upward motion from below (IV.6.3): the top layer bulges in the shape of the
  collider's footprint before the collider breaks through.

Each collider proposes heights from the frame's starting state;
:func:`~.rules.apply_rules` combines the proposals.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from .collision import footprint, hit_mask
from .grid import rest_normals, vertices_of_faces
from .motion import DOWNWARD, UPWARD, ColliderFrame, gate_heights
from .rings import adaptive_filter, euclidean_distance, grid_rings, ring_lift
from .rule_params import RuleParams
from .state import GroundState


class DisplacementProposal(NamedTuple):
    """The top-layer heights one collider asks for, over a vertex window."""

    window: tuple[int, int, int, int]  #: (j0, j1, i0, i1) half-open vertex window
    heights: np.ndarray  #: (j1 - j0, i1 - i0) float64 — displacement, never below the frame's start
    changes: np.ndarray  #: (j1 - j0, i1 - i0) bool — the vertices this collider's rule may move


def propose_displacement(state: GroundState, cf: ColliderFrame, rp: RuleParams,
                         case: str) -> DisplacementProposal | None:
    """This collider's proposed top-layer heights, or None when it asks for none.

    A collider touching the top layer lifts rings around its contact; one
    moving up (``case`` UPWARD) below the top layer, close enough, bulges it.
    """
    g = state.grid
    vwin = cf.window(g, grow=rp.margin)
    if vwin is None or len(rp.ring_heights) == 0:
        return None
    top_faces = hit_mask(cf.hits, 0, vwin)
    if top_faces is not None and top_faces.any():
        got = _ring_proposal(state, cf, rp, case, vwin, top_faces)
    elif case != UPWARD:
        return None
    else:
        got = _bulge_proposal(state, cf, rp, vwin)
    return got if got is None or state.rigid is None else held(state, got)


def held(state: GroundState, p: DisplacementProposal) -> DisplacementProposal:
    """Painted softness: the proposal with the rigid vertices (softness 0) left as they were."""
    j0, j1, i0, i1 = p.window
    rigid = state.rigid[j0:j1, i0:i1]
    if not rigid.any():
        return p
    return DisplacementProposal(p.window, np.where(rigid, state.displacement[j0:j1, i0:i1], p.heights),
                                p.changes & ~rigid)


def depth_cap(state: GroundState, vwin: tuple[int, int, int, int], top_faces: np.ndarray) -> float:
    """Painted softness: the deepest the top-layer contact ``top_faces`` (over the faces of
    ``vwin``) was let carve, ``carvable`` layer spacings; infinite where some face of it may
    carve every layer (softness 1: no cap), or without softness."""
    if state.carvable is None:
        return np.inf
    j0, j1, i0, i1 = vwin
    most = int(state.carvable[j0:j1 - 1, i0:i1 - 1][top_faces].max())
    return np.inf if most >= state.grid.layers else most * state.grid.spacing


def _ring_proposal(state: GroundState, cf: ColliderFrame, rp: RuleParams, case: str,
                   vwin: tuple[int, int, int, int], top_faces: np.ndarray) -> DisplacementProposal:
    """Rings around the top-layer contact, lifted, filtered and gated (IV.5.3, IV.6)."""
    g = state.grid
    j0, j1, i0, i1 = vwin
    prev = state.displacement[j0:j1, i0:i1]
    rings = None

    def grow(contact: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nonlocal rings
        if rp.euclidean:
            dist = euclidean_distance(contact, g.du, g.dv, g.cell)
            lift = ring_lift(dist, rp.ring_heights, euclidean=True)
            rings = np.where(contact, 0, np.minimum(np.ceil(dist), len(rp.ring_heights) + 1)).astype(np.int16)
            rings[rings > len(rp.ring_heights)] = -1
        else:
            rings = grid_rings(contact, len(rp.ring_heights))
            lift = ring_lift(rings, rp.ring_heights, euclidean=False)
        return rings > 0, lift

    heights, changes = ring_chain(
        prev, state.rest[j0:j1, i0:i1], vertices_of_faces(top_faces), cf, rp, case,
        g.vertex_x[i0:i1], g.vertex_y[j0:j1], grow,
        lambda blocky: adaptive_filter(blocky, rings, filter_sizes=rp.filter_sizes),
        cap=depth_cap(state, vwin, top_faces))
    return DisplacementProposal(vwin, heights, changes)


#: ``grow(contact) -> (inside, lift)``: the vertices the rings around the contact set cover
#: (bool) and each vertex's ring height, as a fraction of the penetration depth.
Grow = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def ring_chain(prev: np.ndarray, rest: np.ndarray, contact: np.ndarray, cf: ColliderFrame,
               rp: RuleParams, case: str, xs: np.ndarray, ys: np.ndarray, grow: Grow,
               smooth: Callable[[np.ndarray], np.ndarray], cap: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """The ring rule over one window of vertices (IV.5.3, IV.6): the rings ``grow`` finds
    around ``contact`` (bool, the top layer's contact vertices) lifted by their heights
    times the penetration depth (IV.6.1), capped, the contact itself at rest, ``smooth``
    (the adaptive filter, III.2.5) applied, capped again and gated by the motion case
    (IV.6) against ``prev``, the frame's starting heights, at vertex positions ``xs``,
    ``ys``. Returns (heights, changes): heights equal to ``prev`` outside the rings, and
    the vertices the rings cover. The carving grid (:func:`_ring_proposal`) and the fine
    top layer of a refined tile (:mod:`.refine`) run this one chain with their own rings
    and filters. ``cap``: the penetration depth's most, the depth painted softness let
    carve (:func:`depth_cap`)."""
    # IV.6.1: the deeper the collider below the surface, the higher the rim.
    depth = min(max(0.0, float(rest[contact].max()) - cf.bottom), cap)
    unit = depth * rp.scale * (1.0 - rp.compression)
    inside, lift = grow(contact)
    blocky = np.where(inside, np.minimum(lift * unit, rp.max_height), prev)
    blocky[contact] = 0.0
    target = np.minimum(smooth(blocky), rp.max_height)
    gated = gate_heights(prev, target, DOWNWARD if case == UPWARD else case, xs, ys,
                         cf.centre, cf.velocity, rp.blend_fraction)
    return np.where(inside, gated, prev), inside


def bulge_height(posed, rest_min: float, rp, cell: float) -> float | None:
    """IV.6.3, the bulge from below: how high a collider just under the surface lifts the
    footprint whose lowest rest height is ``rest_min``; None when it is not under the
    surface, or deeper than its own height (at least a cell)."""
    lo, hi = posed.ground_bounds
    gap = rest_min - hi[2]
    reach = max(hi[2] - lo[2], cell)
    if gap <= 0 or gap >= reach:
        return None
    return rp.max_height * (1.0 - gap / reach) * (1.0 - rp.compression)


def _bulge_proposal(state: GroundState, cf: ColliderFrame, rp: RuleParams,
                    vwin: tuple[int, int, int, int]) -> DisplacementProposal | None:
    """IV.6.3: from below, before breaching, bulge in the footprint's shape."""
    from scipy import ndimage  # (on first use: importing SciPy is 0.3 s of a start-up)
    g = state.grid
    j0, j1, i0, i1 = vwin
    foot = footprint(cf.hits, vwin)
    if foot is None or not foot.any():
        return None
    prev = state.displacement[j0:j1, i0:i1]
    rest = state.rest[j0:j1, i0:i1]
    fv = vertices_of_faces(foot)
    height = bulge_height(cf.posed, float(rest[fv].min()), rp, g.cell)
    if height is None:
        return None
    inner = ndimage.distance_transform_edt(fv)
    profile = inner / inner.max()  # highest at the centre, least at the edges
    rings = grid_rings(fv, len(rp.ring_heights))
    blocky = np.where(fv, height * profile, np.where(rings > 0, 0.0, prev))
    # The footprint is filtered like ring 1; the rings around it like their own.
    filt = adaptive_filter(blocky, np.where(fv, 1, rings), filter_sizes=rp.filter_sizes)
    target = np.minimum(filt, rp.max_height)
    changes = fv | (rings > 0)
    return DisplacementProposal(vwin, np.where(changes, np.maximum(prev, target), prev), changes)


def top_normals(state: GroundState, vwin: tuple[int, int, int, int], locked: np.ndarray) -> None:
    """Recompute the top layer's normals over a vertex window from its
    displaced geometry, at the vertices ``locked`` does not hold."""
    g = state.grid
    j0, j1, i0, i1 = vwin
    # one vertex more on each side, so the window's border takes central differences
    a0, a1, b0, b1 = max(j0 - 1, 0), min(j1 + 1, g.nv + 1), max(i0 - 1, 0), min(i1 + 1, g.nu + 1)
    h = state.rest[a0:a1, b0:b1] + state.displacement[a0:a1, b0:b1]
    n = rest_normals(h, g.du, g.dv)[j0 - a0:j1 - a0, i0 - b0:i1 - b0]
    free = ~locked[j0:j1, i0:i1]
    vj, vi = np.nonzero(free)
    state.set_normals(0, vj + j0, vi + i0, n[vj, vi])
