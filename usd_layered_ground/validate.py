"""``usdlayer validate``: check a bake against the USD output contract.

The checks and how they run are in :mod:`usd_layered_ground.usdio.tile_checks`
and :mod:`usd_layered_ground.usdio.validation`. Messages are in USD notation,
e.g. ``</LayeredGround/Layer_002/Tile_000_000.holeIndices> at t=14: index 70
is not carved (displayOpacity 1)``.
"""

from __future__ import annotations

import os
import warnings

from .usdio.validation import validate_path


def validate_file(path: str | os.PathLike) -> list[str]:
    """Validate a bake; the problems found, one line each (empty: valid).

    Built-in validator warnings are issued as Python ``UserWarning``s (the
    CLI prints them as ``usdlayer: warning: ...``); they do not count.
    Raises InputError when the file cannot be opened or is no bake.
    """
    report = validate_path(path)
    for w in report.warnings:
        warnings.warn(w, stacklevel=2)
    return report.problems
