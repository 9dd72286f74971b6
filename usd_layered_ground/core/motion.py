"""A collider's motion at one frame, and what its direction decides (thesis
III.2.3, III.2.6, IV.6).

The velocity of a collider is the motion of the centre of its ground-frame
bound (:attr:`~.collision.Posed.centre`) since one frame ago. Its elevation
picks the motion case; the direction gates which vertices may change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import fixed
from .collision import LayerHit, Posed, vertex_window
from .grid import Grid

#: Motion slower than this many cells per frame counts as no motion.
STILL = 1e-6
#: Motion within this many degrees of the horizontal counts as lateral.
LATERAL_ANGLE = 15.0
#: Half-angle of the front cone of a lateral motion, which gets the full height.
FRONT_HALF_ANGLE = 45.0

#: The motion cases (III.2.6): no motion, down steeper than the downward angle,
#: down between it and the lateral band, within the lateral band, up beyond it.
NONE, DOWNWARD, ANGLED, LATERAL, UPWARD = "none", "downward", "angled", "lateral", "upward"


@dataclass
class ColliderFrame:
    """What the rules need of one collider at one frame, or of one of its
    contacts with the ground (:mod:`.contact`): a deforming collider touching
    it in several places moves differently at each."""

    posed: Posed  #: pose at the frame's timecode
    velocity: np.ndarray  #: (3,) ground frame, per timecode
    hits: list[LayerHit] = field(default_factory=list)  #: every layer hit this frame, all sub-steps
    #: a contact's own: (j0, j1, i0, i1) faces it covers, its centre (3,) and lowest point,
    #: and its name in reports; None for the whole collider
    region: tuple[int, int, int, int] | None = None
    contact_centre: np.ndarray | None = None
    contact_bottom: float | None = None
    label: str | None = None
    #: the collider's own rule parameters (a :class:`.rule_params.RuleParams`), a contact's
    #: its collider's; None: the ground's
    rules: object | None = None

    @property
    def name(self) -> str:
        """The collider's prim path, or a contact's label (``</World/Walker> (contact 2)``)."""
        return self.label or self.posed.name

    @property
    def centre(self) -> np.ndarray:
        """(3,) — the contact's centre, or else the centre of the pose's ground-frame bound."""
        return self.posed.centre if self.contact_centre is None else self.contact_centre

    @property
    def bottom(self) -> float:
        """The lowest point, ground-frame height: the contact's, or the pose's bound's."""
        return float(self.posed.ground_bounds.lo[2]) if self.contact_bottom is None else self.contact_bottom

    def window(self, grid: Grid, grow: int) -> tuple[int, int, int, int] | None:
        """Vertices (j0, j1, i0, i1), half-open, of the faces under the collider's
        ground bound, or its contact's faces, grown by ``grow`` faces."""
        if self.region is None:
            return vertex_window(grid, self.posed, grow)
        j0, j1, i0, i1 = self.region
        j0, i0 = max(j0 - grow, 0), max(i0 - grow, 0)
        j1, i1 = min(j1 + grow, grid.nv), min(i1 + grow, grid.nu)
        return j0, j1 + 1, i0, i1 + 1


def classify(velocity: np.ndarray, cell: float, *, downward_angle: float) -> str:
    """Motion case of a velocity (ground frame, stage units per timecode).

    The elevation is the angle below the horizontal, in degrees: at least
    ``downward_angle`` is DOWNWARD, at least LATERAL_ANGLE is ANGLED, above
    minus LATERAL_ANGLE is LATERAL, and the rest is UPWARD.
    """
    if not np.all(np.isfinite(velocity)):
        raise ValueError(f"velocity {tuple(np.asarray(velocity).tolist())} is not finite")
    speed = fixed.vector_norm(velocity)
    if speed < STILL * cell:
        return NONE
    elevation = math.degrees(math.asin(max(-1.0, min(1.0, -velocity[2] / speed))))
    if elevation >= downward_angle:
        return DOWNWARD
    if elevation >= LATERAL_ANGLE:
        return ANGLED
    if elevation > -LATERAL_ANGLE:
        return LATERAL
    return UPWARD


def motion_gate(positions: np.ndarray, centre: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """(N,) bool — vertices within 90 degrees of the direction of motion (all,
    when there is no motion): only these change at this frame (III.2.3)."""
    if not np.any(velocity):
        return np.ones(len(positions), dtype=bool)
    return fixed.dot(positions - centre, velocity) >= 0


def gate_heights(prev: np.ndarray, target: np.ndarray, case: str, xs: np.ndarray, ys: np.ndarray,
                 centre: np.ndarray, velocity: np.ndarray, blend: float) -> np.ndarray:
    """(nj, ni) — the filtered target combined with the previous heights by
    motion case (IV.6); never below ``prev``.

    prev, target : (nj, ni) — heights over a vertex window at ``xs`` (ni,), ``ys`` (nj,)
    centre, velocity : (3,) — the collider's, ground frame
    blend : the share of the target the sides of a lateral or angled motion get

    NONE, DOWNWARD, UPWARD rise all around. ANGLED rises all around with a
    gain from ``blend`` behind to 1 in front. LATERAL rises fully in the front
    cone (within FRONT_HALF_ANGLE of the horizontal motion), to the mean of the
    previous height and ``blend`` times the target at the sides (up to 90
    degrees), and not at all behind.
    """
    if case in (NONE, DOWNWARD, UPWARD):
        return np.maximum(prev, target)  # rise all around
    d = velocity[:2] / max(fixed.vector_norm(velocity[:2]), 1e-300)
    qx, qy = np.meshgrid(xs - centre[0], ys - centre[1])
    qn = np.hypot(qx, qy)
    cos = np.where(qn > 0, (qx * d[0] + qy * d[1]) / np.maximum(qn, 1e-300), 1.0)
    if case == ANGLED:
        # The overlapping shape: all around, biased forward (Figs. 40-42).
        gain = blend + (1.0 - blend) * 0.5 * (1.0 + cos)
        return np.maximum(prev, gain * target)
    # Lateral (Figs. 43-45): full height in front, a blended fraction averaged
    # with the previous height toward the sides, nothing behind.
    front = cos >= math.cos(math.radians(FRONT_HALF_ANGLE))
    side = (cos >= 0) & ~front
    out = prev.copy()
    out[front] = np.maximum(prev[front], target[front])
    out[side] = np.maximum(prev[side], 0.5 * (prev[side] + blend * target[side]))
    return out
