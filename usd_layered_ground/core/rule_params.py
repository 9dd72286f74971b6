"""The rule parameters in the units the kernels use, and the one place they
are converted from the bake's parameters.

The bake's parameters (:class:`usd_layered_ground.params.Params`) speak as the
user does: ``displacement_max`` in layer spacings, ``ring_metric`` as a word.
:meth:`RuleParams.from_params` turns them into stage units and flags once;
nothing past it sees a layer-spacing value.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .grid import Grid


def max_height(displacement_max: float, spacing: float) -> float:
    """Highest rise of the top layer above its rest surface, in stage units,
    from ``displacement_max`` in layer spacings and the layer spacing in stage units."""
    return displacement_max * spacing


@dataclass
class RuleParams:
    """The rule parameters, in the units the kernels use."""

    ring_heights: np.ndarray  #: (R,) float — ring r's lift, as a fraction of the penetration depth
    filter_sizes: np.ndarray  #: (R,) int — ring r's box filter half-width, vertices
    scale: float  #: multiplier of every ring height (no unit)
    max_height: float  #: highest rise of the top layer above rest, stage units
    euclidean: bool  #: rings by exact distance (True) or by grid growth (False)
    blend_fraction: float  #: share of the target the sides of a lateral or angled motion get
    downward_angle: float  #: degrees below the horizontal from which motion is downward
    compression: float  #: fraction of the carved volume compacted, not displaced
    conserve: bool  #: rescale each frame's rise so displaced volume follows carved volume
    refill: float = 0.0  #: fraction of a rise next to an old hole that falls into it (core.settle)
    repose_angle: float = 90.0  #: degrees: walls steeper than this slump (core.settle)
    settle_rate: float = 0.0  #: settling steps per second of shot time (0: none)
    #: layer spacings of fresh matter per second of shot time at this frame (core.accumulate; 0: none)
    accumulation_rate: float = 0.0
    refine: int = 1  #: the top layer's refinement factor in stretched tiles (core.refine); 1: off
    refine_stretch: float = 1.5  #: a tile refines once a face edge is this many times its rest length

    @classmethod
    def from_params(cls, p, grid: Grid) -> "RuleParams":
        """From the bake's :class:`~usd_layered_ground.params.Params` ``p``
        (duck-typed: the core does not import it) on ``grid``."""
        return cls(np.asarray(p.ring_heights, float), np.asarray(p.filter_sizes, int),
                   p.displacement_scale, max_height(p.displacement_max, grid.spacing),
                   p.ring_metric == "euclidean", p.blend_fraction, p.downward_angle, p.compression,
                   p.conserve,
                   float(getattr(p, "refill", 0.0)), float(getattr(p, "repose_angle", 90.0)),
                   float(getattr(p, "settle_rate", 0.0)), float(getattr(p, "accumulation_rate", 0.0)),
                   int(getattr(p, "refine", 1)), float(getattr(p, "refine_stretch", 1.5)))

    @property
    def margin(self) -> int:
        """Vertices around a collider's footprint that its rings and filter can reach."""
        return len(self.ring_heights) + int(self.filter_sizes.max(initial=0)) + 2

    def same_as(self, other: "RuleParams") -> bool:
        """Whether two frames' rules are the same (keyed parameters can change them)."""
        return all(np.array_equal(a, b) for a, b in zip(dataclasses.astuple(self), dataclasses.astuple(other)))
