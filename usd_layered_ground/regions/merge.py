"""Merging the region files of a split bake into OUT, the serial bake (:mod:`..baking.plan`)."""

from __future__ import annotations

import os
from pathlib import Path

from ..baking.plan import region_path
from ..errors import UsageError, check_replaceable
from . import files


def merge(output: str | os.PathLike, n: int | None = None, *, overwrite: bool = False) -> list[Path]:
    """Put the region files of a bake into ``output``; returns the region files used.

    n : the split's region count; by default the one the region files beside
        ``output`` name (all of one split). UsageError, naming them, for a
        region missing, unfinished, of another split or bake, or stale.
    """
    output = Path(output)
    if n is not None and n < 1:
        raise UsageError(f"--regions {n}: a split has at least 1 region")
    if not output.parent.is_dir():
        raise UsageError(f"cannot merge @{output}@: no folder @{output.parent}@")
    check_replaceable(output, overwrite=overwrite)  # a directory, or OUT without overwrite: at once
    if n is None:
        n = files.region_count(output)
    paths = missing_regions(output, n)
    files.merge_files(output, paths, n)
    return paths


def missing_regions(output: str | os.PathLike, n: int) -> list[Path]:
    """The region files of an n-region split of ``output``; UsageError naming those missing."""
    paths = [region_path(output, k, n) for k in range(1, n + 1)]
    missing = [p for p in paths if not p.exists()]
    if missing:
        names = ", ".join(f"@{p.name}@" for p in missing)
        raise UsageError(f"cannot merge @{output}@: region file(s) {names} of the {n}-region split "
                         f"are missing (unfinished: bake them with --region K/{n})")
    return paths
