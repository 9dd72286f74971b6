"""``usdlayer validate``: check a bake against the USD output contract.

The checks and how they run are in :mod:`usd_layered_ground.tools.tile_checks`
and :mod:`usd_layered_ground.tools.validation`. Messages are in USD notation,
e.g. ``</LayeredGround/Layer_002/Tile_000_000.holeIndices> at t=14: index 70
is not carved (displayOpacity 1)``.

A bake is judged by what its own layer authors. The input it sublayers is
validated on its own; its problems are the input's, said in a warning that
names the file, not problems of the bake (unless ``strict``).
"""

from __future__ import annotations

import os
import warnings

from ..words import count
from .validation import validate_path


def input_warning(name: str, problems: list[str]) -> str:
    """One line for an input's problems: whose they are, and that they do not fail."""
    return (f"the input @{name}@ (composed under the bake) has {count(len(problems), 'problem')} of its "
            f"own, not the bake's; they do not fail validate (--strict or strict=True makes them): "
            + "; ".join(problems))


def validate_file(path: str | os.PathLike, *, strict: bool = False) -> list[str]:
    """Validate a bake; the problems found, one line each (empty: valid).

    Problems of what the bake sublayers (its input) are not the bake's: each
    input with any is issued as one ``UserWarning`` naming the file, unless
    ``strict``, which counts them as problems (``the input @shot.usda@: ...``).
    Built-in validator warnings are issued as ``UserWarning``s too (the CLI
    prints them as ``usdlayer: warning: ...``); they do not count.
    Raises InputError when the file cannot be opened or is no bake.
    """
    report = validate_path(path)
    for w in report.warnings:
        warnings.warn(w, stacklevel=2)
    problems = list(report.problems)
    for name, theirs in report.inputs:
        if theirs and strict:
            problems += [f"the input @{name}@: {p}" for p in theirs]
        elif theirs:
            warnings.warn(input_warning(name, theirs), stacklevel=2)
    return problems
