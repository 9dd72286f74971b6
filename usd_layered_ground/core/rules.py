"""The interaction rules of the thesis, applied once per frame.

- Rim normals (III.2.3, IV.4): :mod:`.rim`.
- Top-layer displacement (III.2.4, III.2.5, IV.5.3, IV.6), the upward bulge
  (IV.6.3): :mod:`.displacement`, gated by the motion cases of :mod:`.motion`.
- Mass balance (III.2.4, conserve mode): here, over every collider's rise.

Several colliders: every collider's proposal is computed from the state at
the start of the frame and the proposals are combined by their maximum, so the
order of colliders never matters. Carving is their union.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .displacement import propose_displacement, top_normals
from .grid import vertices_of_faces
from .motion import ColliderFrame, classify
from .rim import apply_rim_normals
from .rule_params import RuleParams
from .state import GroundState

__all__ = ["CONSERVE_MAX_SCALE", "ColliderFrame", "RuleParams", "RuleStats", "apply_rules"]

#: Conserve mode rescales a frame's height increments by at most this factor.
CONSERVE_MAX_SCALE = 50.0


@dataclass
class RuleStats:
    """What one frame's rules did."""

    displaced_delta: float = 0.0  #: change of the volume above the rest surface, stage units^3
    cases: dict[str, str] = field(default_factory=dict)  #: collider -> motion case


def apply_rules(state: GroundState, frames: list[ColliderFrame], rp: RuleParams,
                locked: np.ndarray, *, carved_total: float, displaced_total: float) -> RuleStats:
    """Apply every rule for one frame.

    locked : (nv + 1, nu + 1) bool — top-layer vertices whose normal faces a
        collider (rim normals persist; the geometry does not overwrite them)
    carved_total, displaced_total : volumes so far (stage units^3), for conserve mode
    """
    g = state.grid
    stats = RuleStats()
    stats.cases = {cf.name: classify(cf.velocity, g.cell, downward_angle=rp.downward_angle)
                   for cf in frames}
    # Every proposal reads the frame's starting state ...
    proposals = [got for cf in frames
                 if (got := propose_displacement(state, cf, rp, stats.cases[cf.name])) is not None]
    if proposals:
        ncols = g.nu + 1
        windows = [p.window for p in proposals]
        flat = [((np.arange(w[0], w[1])[:, None] * ncols + np.arange(w[2], w[3])[None, :]).ravel())
                for w in windows]
        union = np.unique(np.concatenate(flat))
        start = state.displacement.ravel()[union]
        positions = [np.searchsorted(union, f) for f in flat]
        # ... and they combine by their maximum, so collider order never matters.
        raw = start.copy()
        moving = np.zeros(len(union), dtype=bool)
        for pos, p in zip(positions, proposals):
            np.maximum.at(raw, pos, p.heights.ravel())
            moving[pos[p.changes.ravel()]] = True
        carved_pos = np.concatenate([
            pos[vertices_of_faces(state.opacity[0, w[0]:w[1] - 1, w[2]:w[3] - 1] == 0).ravel()]
            for pos, w in zip(positions, windows)])
        area = g.du * g.dv

        def settle(gain: float) -> np.ndarray:
            out = np.where(moving, np.maximum(start, np.minimum(gain * raw, rp.max_height)), start)
            # Carved faces of the top layer keep their vertices at rest (IV.5.3).
            out[carved_pos] = 0.0
            return out

        def volume(h: np.ndarray) -> float:
            return float((np.maximum(h, 0) - np.maximum(start, 0)).sum()) * area

        new = settle(1.0)
        if rp.conserve:
            # III.2.4: scale the frame's rim so the displaced volume follows the
            # carved one; the rise grows monotonically with the gain: bisect it.
            need = (1.0 - rp.compression) * carved_total - displaced_total
            lo, hi = 0.0, CONSERVE_MAX_SCALE
            if volume(settle(hi)) <= need:
                new = settle(hi)
            elif volume(settle(lo)) >= need:
                new = settle(lo)
            else:
                for _ in range(40):
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if volume(settle(mid)) < need else (lo, mid)
                new = settle(hi)
        stats.displaced_delta = volume(new)
        for pos, w in zip(positions, windows):
            j0, j1, i0, i1 = w
            state.set_displacement(w, new[pos].reshape(j1 - j0, i1 - i0))
    apply_rim_normals(state, frames, locked)
    for p in proposals:
        top_normals(state, p.window, locked)
    return stats
