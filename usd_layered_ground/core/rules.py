"""The interaction rules of the thesis, applied once per frame.

- Rim normals (III.2.3, IV.4): :mod:`.rim`.
- Top-layer displacement (III.2.4, III.2.5, IV.5.3, IV.6), the upward bulge
  (IV.6.3): :mod:`.displacement`, gated by the motion cases of :mod:`.motion`.
- Mass balance (III.2.4, conserve mode): here, per collider. Each collider's
  rise is scaled by a gain of its own so that the volume it displaced follows
  the volume it carved (a :class:`Ledger` keeps both), then the scaled rises
  combine by their maximum. A collider's balance depends on nothing but its
  own carving and the ground it meets, so colliders apart from one another
  bake apart to the same result (region bakes); with one collider it is the
  balance of the whole ground.

Several colliders: every collider's proposal is computed from the state at
the start of the frame and the proposals are combined by their maximum, so the
order of colliders never matters. Carving is their union.

A collider's own rule parameters (:attr:`ColliderFrame.rules`, None: the
ground's ``rp``) make its proposal (ring heights, scale, highest rise, blend,
compression) and its balance in conserve mode. The proposals still combine by
their maximum: where two colliders' rings meet, the higher rise stands,
whichever collider's rules made it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .displacement import propose_displacement, top_normals
from .grid import vertices_of_faces
from .motion import ColliderFrame, classify
from .rim import apply_rim_normals
from .shade import shade_top
from .rule_params import RuleParams
from .settle import refill
from .state import GroundState

__all__ = ["CONSERVE_MAX_SCALE", "ColliderFrame", "RuleParams", "RuleStats", "apply_rules"]

#: Conserve mode rescales a frame's height increments by at most this factor.
CONSERVE_MAX_SCALE = 50.0


@dataclass
class Ledger:
    """Conserve mode's books, per collider (prim path): the volume it carved and the
    volume its rise displaced so far, stage units^3."""

    carved: dict[str, float] = field(default_factory=dict)
    displaced: dict[str, float] = field(default_factory=dict)


@dataclass
class RuleStats:
    """What one frame's rules did."""

    displaced_delta: float = 0.0  #: change of the volume above the rest surface, stage units^3
    cases: dict[str, str] = field(default_factory=dict)  #: collider -> motion case
    refilled_voxels: int = 0  #: carved voxels the rise refilled (core.settle.refill)


def apply_rules(state: GroundState, frames: list[ColliderFrame], rp: RuleParams,
                locked: np.ndarray, *, ledger: Ledger | None = None, carved_total: float = 0.0,
                displaced_total: float = 0.0, occupied: list | None = None) -> RuleStats:
    """Apply every rule for one frame.

    locked : (nv + 1, nu + 1) bool — top-layer vertices whose normal faces a
        collider (rim normals persist; the geometry does not overwrite them)
    ledger : for conserve mode, each collider's volumes so far, this frame's
        carving included; updated with the volume each one displaces. Without
        one, every collider starts from ``carved_total`` and ``displaced_total``.
    occupied : every collider's hits at this frame, for where a collider is (refill leaves
        its columns alone); None: the frames' own (with painted softness, :func:`.step.step`
        gives those in the layers it keeps whole too)
    """
    g = state.grid
    stats = RuleStats()
    stats.cases = {cf.name: classify(cf.velocity, g.cell, downward_angle=rp.downward_angle)
                   for cf in frames}
    # Every proposal reads the frame's starting state, each with its collider's own rules ...
    owned = [(cf.posed.name, got) for cf in frames
             if (got := propose_displacement(state, cf, cf.rules or rp, stats.cases[cf.name])) is not None]
    own = {cf.posed.name: cf.rules for cf in frames if cf.rules is not None}
    proposals = [p for _, p in owned]
    if proposals:
        ncols = g.nu + 1
        windows = [p.window for p in proposals]
        flat = [((np.arange(w[0], w[1])[:, None] * ncols + np.arange(w[2], w[3])[None, :]).ravel())
                for w in windows]
        if len(flat) == 1:  # one window: its vertices, in order, are the union
            union, positions = flat[0], [np.arange(len(flat[0]))]
        else:
            union = np.unique(np.concatenate(flat))
            positions = [np.searchsorted(union, f) for f in flat]
        start = state.displacement.ravel()[union]
        # ... and they combine by their maximum, so collider order never matters.
        raw = start.copy()
        moving = np.zeros(len(union), dtype=bool)
        for pos, p in zip(positions, proposals):
            # (a window's positions are distinct: a plain maximum, not the 10x slower np.maximum.at)
            raw[pos] = np.maximum(raw[pos], p.heights.ravel())
            moving[pos[p.changes.ravel()]] = True
        carved_pos = np.concatenate([
            pos[vertices_of_faces(state.opacity[0, w[0]:w[1] - 1, w[2]:w[3] - 1] == 0).ravel()]
            for pos, w in zip(positions, windows)])
        area = g.du * g.dv
        if rp.conserve or own and any(r.conserve for r in own.values()):
            if ledger is None:
                ledger = Ledger({cf.posed.name: carved_total for cf in frames},
                                {cf.posed.name: displaced_total for cf in frames})
            new = _conserved(start, positions, owned, carved_pos, rp, area, ledger, own)
        else:  # (each proposal is capped by its own rules' max_height already: this cap is the highest)
            top = max([rp.max_height, *(r.max_height for r in own.values())])
            new = _lifted(start, raw, moving, carved_pos, 1.0, top)
        if rp.refill > 0:  # each collider's rise next to an old hole falls into it, in name order
            hits = occupied if occupied is not None else [h for cf in frames for h in cf.hits]
            for name, pos, p in sorted(((n, pos, p) for (n, p), pos in zip(owned, positions)),
                                       key=lambda x: x[0]):
                j0, j1, i0, i1 = p.window
                shape = (j1 - j0, i1 - i0)
                got, n = refill(state, p.window, start[pos].reshape(shape), new[pos].reshape(shape), hits,
                                rp.refill, locked, len(rp.ring_heights))
                if n:  # (conserve mode: the ledger's displaced volume already holds the refill)
                    new[pos] = got.ravel()
                    stats.refilled_voxels += n
        stats.displaced_delta = _volume(new, start, area)
        for pos, w in zip(positions, windows):
            j0, j1, i0, i1 = w
            state.set_displacement(w, new[pos].reshape(j1 - j0, i1 - i0))
    apply_rim_normals(state, frames, locked)
    for p in proposals:
        top_normals(state, p.window, locked)
    if state.outline is not None:  # outline 'contour': no top-layer normal faces a face away
        for p in proposals:
            shade_top(state, p.window)
    return stats


def _conserved(start: np.ndarray, positions: list[np.ndarray], owned: list, carved_pos: np.ndarray,
               rp: RuleParams, area: float, ledger: Ledger, own: dict | None = None) -> np.ndarray:
    """Conserve mode (III.2.4): each collider's rise scaled by its own gain, so
    that the volume it displaces follows the volume it carved; the rise grows
    monotonically with the gain, which is bisected. The scaled rises combine
    by their maximum, and carved faces of the top layer keep their vertices at
    rest. Returns the heights over the union of windows. A collider with rules
    of its own (``own``, by name) balances with its own compression and
    highest rise, or rises unscaled where its own conserve mode is off."""
    new = start.copy()
    names = sorted({name for name, _ in owned})
    for name in names:
        rp_c = own.get(name, rp) if own else rp
        mine = [i for i, (n, _) in enumerate(owned) if n == name]
        pos = np.unique(np.concatenate([positions[i] for i in mine]))
        at = {int(v): k for k, v in enumerate(pos)}
        raw, moving = start[pos].copy(), np.zeros(len(pos), dtype=bool)
        for i in mine:
            local = np.fromiter((at[int(v)] for v in positions[i]), dtype=np.int64, count=len(positions[i]))
            np.maximum.at(raw, local, owned[i][1].heights.ravel())
            moving[local[owned[i][1].changes.ravel()]] = True
        s0 = start[pos]
        carved = np.isin(pos, carved_pos)

        def lifted(gain: float) -> np.ndarray:
            return _lifted(s0, raw, moving, carved, gain, rp_c.max_height)

        def volume(h: np.ndarray) -> float:
            return _volume(h, s0, area)

        if not rp_c.conserve:  # its own conserve mode off: its rise as proposed
            new[pos] = np.maximum(new[pos], lifted(1.0))
            continue
        need = (1.0 - rp_c.compression) * ledger.carved.get(name, 0.0) - ledger.displaced.get(name, 0.0)
        lo, hi = 0.0, CONSERVE_MAX_SCALE
        if volume(lifted(hi)) <= need:
            mine_new = lifted(hi)
        elif volume(lifted(lo)) >= need:
            mine_new = lifted(lo)
        else:
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if volume(lifted(mid)) < need else (lo, mid)
            mine_new = lifted(hi)
        ledger.displaced[name] = ledger.displaced.get(name, 0.0) + volume(mine_new)
        new[pos] = np.maximum(new[pos], mine_new)
    new[carved_pos] = 0.0
    return new


def _lifted(start: np.ndarray, raw: np.ndarray, moving: np.ndarray, carved, gain: float,
            max_height: float) -> np.ndarray:
    """Heights where the rise ``raw`` scaled by ``gain`` lifts the moving vertices,
    never below the start nor above ``max_height``; carved faces of the top
    layer keep their vertices (``carved``: indices or a mask) at rest (IV.5.3)."""
    out = np.where(moving, np.maximum(start, np.minimum(gain * raw, max_height)), start)
    out[carved] = 0.0
    return out


def _volume(h: np.ndarray, start: np.ndarray, area: float) -> float:
    """The volume ``h`` raises above the rest surface beyond ``start``, stage units^3."""
    return float((np.maximum(h, 0) - np.maximum(start, 0)).sum()) * area
