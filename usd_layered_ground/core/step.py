"""One frame of the method, on the ground state alone: pure numpy.

The bake loop poses every collider at a frame (and at its sub-steps) and
hands the poses to :func:`step`, which changes the :class:`GroundState`:

1. carve every crossed layer under each pose (thesis III.2.1, III.2.2, IV.3:
   :func:`.collision.collide`, :meth:`GroundState.carve_stack`);
2. apply the rules (:func:`.rules.apply_rules`): the motion case from the
   velocity (III.2.6, IV.6), rim normals (III.2.3, IV.4), rings and their
   heights (IV.5.3), the adaptive filter (III.2.5) and conserve mode
   (III.2.4);
3. settle (:mod:`.settle`), then add the fresh matter due (:mod:`.accumulate`).

The velocity rule lives here too (:func:`velocity`): a collider's velocity is
the centre of its ground-frame bound (:attr:`.collision.Posed.centre`) now
minus one frame ago.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import accumulate, collision, outline, refine, rules, settle
from .collision import Posed
from .contact import split_contacts
from .motion import ColliderFrame, classify
from .rule_params import RuleParams
from .state import GroundState


def velocity(before: Posed | None, now: Posed, after: Posed | None = None) -> np.ndarray:
    """(3,) ground frame, stage units per frame: the centre now minus one frame
    ago; at a collider's first frame (``before`` None), the centre at the next
    frame minus now; zero when neither is known."""
    if before is not None:
        return now.centre - before.centre
    if after is not None:
        return after.centre - now.centre
    return np.zeros(3)


def substep_times(t_prev: float, t: float, n: int) -> list[float]:
    """The ``n`` sample times after ``t_prev`` up to ``t``, evenly spaced, ``t`` last."""
    return [t_prev + (t - t_prev) * s / n for s in range(1, n + 1)]


def same_pose(a: Posed, b: Posed) -> bool:
    """Whether two poses are the same collider in the same place: equal
    transforms, and equal shapes (sizes, or a mesh's points)."""
    if a is b:
        return True
    if not np.array_equal(a.to_ground, b.to_ground) or type(a.shape) is not type(b.shape):
        return False
    if a.shape is b.shape:
        return True
    va, vb = vars(a.shape), vars(b.shape)
    return va.keys() == vb.keys() and all(
        np.array_equal(va[k], vb[k]) if isinstance(va[k], np.ndarray) else va[k] == vb[k] for k in va)


def _apart(a: tuple[int, int, int, int] | None, b: tuple[int, int, int, int] | None) -> bool:
    """Whether two vertex windows share no vertex."""
    return a is None or b is None or a[1] <= b[0] or b[1] <= a[0] or a[3] <= b[2] or b[3] <= a[2]


@dataclass
class ColliderMotion:
    """One collider over one frame, as the bake loop posed it."""

    posed: Posed  #: the pose at the frame's timecode
    velocity: np.ndarray  #: (3,) ground frame, stage units per frame (see :func:`velocity`)
    samples: list[tuple[float, Posed]]  #: (time, pose) of every sub-step, the frame's own last
    #: the same pose as at the previous frame, with no sub-step (see :func:`same_pose`)
    still: bool = False
    #: the pose one frame ago, for a deforming collider's motion per contact (:mod:`.contact`)
    before: Posed | None = None
    #: the collider's own rule parameters at this frame, or None: the ground's (``rp``)
    rules: RuleParams | None = None
    #: its own rule parameters differ from the previous frame's (a keyed one): it is not still
    rules_changed: bool = False


@dataclass
class FrameStats:
    """What one :func:`step` did."""

    carved_faces_new: int = 0  #: faces newly carved at this frame, all layers
    carved_volume_new: float = 0.0  #: their volume, stage units^3
    displaced_delta: float = 0.0  #: change of the volume above the rest surface, stage units^3
    cases: dict[str, str] = field(default_factory=dict)  #: collider -> motion case
    touched: set[str] = field(default_factory=set)  #: colliders that hit some layer
    #: collider -> inside tests run (one per pose sample; 0 for a collider whose
    #: result is already in the state, see :func:`step`)
    inside_queries: dict[str, int] = field(default_factory=dict)
    #: collider -> the vertex window its rules may reach at this frame
    windows: dict[str, tuple[int, int, int, int] | None] = field(default_factory=dict)
    refilled_voxels: int = 0  #: carved voxels made opaque again by refill (core.settle)
    settled_voxels: int = 0  #: voxels settling moved, each from a wall or roof into a hole
    accumulated_voxels: int = 0  #: carved voxels fresh matter filled (core.accumulate)
    #: change of the volume above the rest surface fresh matter made (rims settling: < 0), stage units^3
    accumulated_displaced: float = 0.0
    seconds_collision: float = 0.0
    seconds_rules: float = 0.0


def step(state: GroundState, face_heights: np.ndarray, motions: list[ColliderMotion],
         rp: RuleParams, locked: np.ndarray, *, ledger: rules.Ledger,
         previous: dict[str, tuple[int, int, int, int] | None] | None = None,
         ceiling: float = np.inf, rules_changed: bool = False, settle_steps: int = 0,
         active: set | None = None, accrual: accumulate.Accrual | None = None) -> FrameStats:
    """Carve, then apply the rules, for one frame.

    face_heights : (nv, nu) rest height of each face centre (top layer)
    locked : (nv + 1, nu + 1) bool — top-layer vertices whose rim normal
        persists; updated in place
    ledger : each collider's carved and displaced volumes before this frame
        (conserve mode); updated with this frame's
        (for conserve mode)
    previous : the previous frame's :attr:`FrameStats.windows`
    ceiling : the top of the layer volume, ground-frame height: a deforming
        collider's points below it are in the ground (:mod:`.contact`)
    rules_changed : the rules' parameters differ from the previous frame's (a
        keyed parameter): no collider is left out as still
    settle_steps : settling steps due at this frame (:func:`.settle.steps_between`)
    active : the tiles settling acts on (:func:`.settle.settle`), grown here
        around every collider's window; updated in place
    accrual : the fresh matter due at this frame (:meth:`.accumulate.Accumulation.due`), added
        last; None: accumulation is off in this bake

    A collider whose result is already in the state is left out, with no
    inside test: it is still (the same pose as at the previous frame, where it
    took part), its conserve mode is off (its balance is taken anew each frame),
    neither the ground's rules nor its own changed (``rules_changed``,
    :attr:`ColliderMotion.rules_changed`), and no
    other collider's window, at this frame or the previous one, shares a
    vertex with its own. Its carving and rules would then change nothing:
    the faces it covers are carved, its proposed heights are those it
    proposed before, over the same heights, and they combine by their maximum.
    """
    g = state.grid
    stats = FrameStats()
    t0 = time.perf_counter()
    previous = previous or {}
    grow = rp.margin + 2  # the rings and the filter, and the rim's one ring beyond the carving
    # matter moves back: every collider is tested
    moves = rp.refill > 0 or settle.settles(rp) or accrual is not None
    stats.windows = {m.posed.name: collision.vertex_window(g, m.posed, grow) for m in motions}
    frames = []
    #: painted softness: every collider's hits, those in layers it keeps whole too (a collider there
    #: still holds its column: settling's floor, no refill or fresh matter under it); None without
    occupied = [] if state.carvable is not None else None
    poses = []  #: every pose of the colliders tested, for the hole outlines (core.outline)
    for m in motions:
        name = m.posed.name
        if m.still and not (m.rules or rp).conserve and not rules_changed and not m.rules_changed \
                and not moves and name in previous and all(
                _apart(stats.windows[name], w) for other in stats.windows if other != name
                for w in (stats.windows[other], previous.get(other))):
            stats.inside_queries[name] = 0
            continue
        stats.inside_queries[name] = len(m.samples)
        poses.extend(posed for _, posed in m.samples)
        cf = ColliderFrame(m.posed, m.velocity, rules=m.rules)
        carved = 0
        for _, posed in m.samples:
            hits = collision.collide(g, face_heights, posed)
            if state.carvable is not None:  # painted softness: the layers it keeps whole
                occupied.extend(hits)
                hits = collision.within(hits, state.carvable)
            if hits:  # consecutive layers over one window: carved as one stack
                carved += state.carve_stack(hits[0].stack_start, hits[0].window, hits[0].stack)
                cf.hits.extend(hits)
        stats.carved_faces_new += carved
        ledger.carved[name] = ledger.carved.get(name, 0.0) + carved * (g.face_area * g.spacing)
        if cf.hits:
            stats.touched.add(m.posed.name)
        if m.before is not None and getattr(m.posed.shape, "deforming", False):
            frames.extend(split_contacts(g, cf, m.before, ceiling))
        else:
            frames.append(cf)
    stats.carved_volume_new = stats.carved_faces_new * (g.face_area * g.spacing)
    if state.outline is not None:  # outline 'contour': the edges onto the colliders' contour
        carving = [h for cf in frames for h in cf.hits]
        outline.trace(state, carving, poses, carving if occupied is None else occupied,
                      [[posed for _, posed in m.samples] for m in sorted(motions, key=lambda m: m.posed.name)
                       if m.posed.name in stats.touched])
    t1 = time.perf_counter()
    refine.reach(state, frames, rp)  # refine > 1: the fine top layer where the rules may reach
    held = [h for cf in frames for h in cf.hits] if occupied is None else occupied
    st = rules.apply_rules(state, frames, rp, locked, ledger=ledger, occupied=held)
    refine.refine_step(state, frames, rp, st.cases)  # refine > 1: the fine top layer, on the same rules
    stats.displaced_delta = st.displaced_delta
    stats.refilled_voxels = st.refilled_voxels
    if settle.settles(rp) and active is not None:
        reach = settle.settle_reach(g, rp)
        for w in stats.windows.values():
            if w is not None:
                rows, cols = g.tiles_of_vertices(max(w[0] - reach, 0), min(w[1] + reach, g.nv + 1),
                                                 max(w[2] - reach, 0), min(w[3] + reach, g.nu + 1))
                active.update((r, c) for r in rows for c in cols)
        stats.settled_voxels = settle.settle(state, settle_steps, active, held, rp, face_heights, locked)
    if accrual is not None:  # fresh matter, once the colliders have acted (core.accumulate)
        got = accumulate.accumulate(state, accrual, held, locked)
        stats.accumulated_voxels, stats.accumulated_displaced = got.voxels, got.displaced
        stats.displaced_delta += got.displaced
    if state.outline is not None and moves:  # edges the colliders no longer make go back to the grid
        outline.release(state)
    # A collider left out is still: its case is that of no motion.
    stats.cases = {m.posed.name: classify(m.velocity, g.cell, downward_angle=rp.downward_angle)
                   for m in motions if m.posed.name not in st.cases and not any(
                       c.startswith(m.posed.name + " (contact ") for c in st.cases)}
    stats.cases.update(st.cases)
    stats.seconds_collision, stats.seconds_rules = t1 - t0, time.perf_counter() - t1
    return stats
