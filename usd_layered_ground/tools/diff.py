"""``usdlayer diff``: compare two bakes spec by spec and sample by sample.

Only the *root layers* are compared; the sublayered input is not composed, so
two bakes of one input compare equal wherever they sit on disk. Everything
authored in the root layer counts:

- layer metadata (``upAxis``, ``metersPerUnit``, time codes, ``defaultPrim``,
  ...), except that a sublayer is compared by its file name only, since its
  relative path depends on the folder of the output;
- every prim spec and its metadata (specifier, type, API schemas,
  ``customData``);
- every property spec: type, metadata (``interpolation``, variability, ...),
  default value and every time sample, first the set of times, then the
  value at each common time.

Float-valued data (scalars, arrays, vectors) compares within
``|a - b| <= atol + rtol * |b|`` (``numpy.isclose``); ints, bools, tokens,
strings and paths compare exactly. Arrays are viewed with ``np.asarray``,
which is zero-copy on Vt arrays, so a file of a few hundred MB compares at
memory speed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..usd.stage_files import open_layer
from .layer_diff import compare_layers

#: Default tolerances, shared with the CLI: float32 samples of one bake
#: repeated agree exactly, so these only absorb platform rounding.
RTOL = 1e-6
ATOL = 1e-6
#: Difference lines kept by default.
LIMIT = 10


@dataclass
class DiffResult:
    """Outcome of :func:`diff_files`.

    count : total number of differences found.
    lines : the first ``limit`` of them, one line each, in USD notation.
    """

    count: int = 0
    lines: list[str] = field(default_factory=list)


class _Collector:
    def __init__(self, limit: int):
        self.limit = max(0, limit)
        self.result = DiffResult()

    def add(self, line: str) -> None:
        self.result.count += 1
        if len(self.result.lines) < self.limit:
            self.result.lines.append(line)


def diff_files(a: str | os.PathLike, b: str | os.PathLike, *, rtol: float = RTOL, atol: float = ATOL,
               limit: int = LIMIT) -> DiffResult:
    """Compare the root layers of files ``a`` and ``b``.

    rtol, atol : tolerances for float-valued data (see ``numpy.isclose``).
    limit : keep at most this many difference lines; ``count`` counts them all.

    Raises InputError when either file cannot be opened.
    """
    la, lb = open_layer(a), open_layer(b)
    out = _Collector(limit)
    layouts = _layouts(la, lb, os.fspath(a), os.fspath(b))
    if layouts:  # said first: the prims and arrays it makes differ follow
        out.add(layouts)
    compare_layers(la, lb, lambda va, vb: describe_difference(va, vb, rtol=rtol, atol=atol), out.add)
    return out.result


def _layouts(la, lb, a: str, b: str) -> str | None:
    """One line when two bakes lay out other tiles (contract v7: which tiles have meshes, the rest
    cover over the others), else None (the same tiles, or files that are no bakes)."""
    from ..errors import InputError
    from ..usd.contract import read_bake

    try:
        ba, bb = read_bake(la, a), read_bake(lb, b)
    except InputError:
        return None
    if ba.grid != bb.grid:
        return None  # (the grid's own difference is said)
    ta, tb = set(ba.reached_tiles()), set(bb.reached_tiles())
    if ta == tb:
        return None
    n = len(ba.tiles())

    def say(bake, tiles) -> str:
        return f"{len(tiles)} of {n} tiles" + ("" if bake.cover is None else f" (a rest cover, {bake.cover.form}, over the others)")

    return (f"the layouts differ: A lays out {say(ba, ta)}, B {say(bb, tb)}; {len(ta - tb)} only in A, "
            f"{len(tb - ta)} only in B (contract v7 lays out the tiles the colliders reach)")


# ----------------------------------------------------------------------
# Value comparison


def _numeric(v) -> np.ndarray | None:
    """An ndarray view of a numeric value (Vt array, Gf vector or matrix,
    Python number), or None for values compared exactly as objects."""
    if isinstance(v, bool):
        return None
    if isinstance(v, (int, float)):
        return np.asarray(v)
    module = type(v).__module__
    if module.startswith("pxr.Vt") or module.startswith("pxr.Gf"):
        try:
            arr = np.asarray(v)
        except (TypeError, ValueError):
            return None
        if arr.dtype.kind in "fiub":
            return arr
    return None


def _fmt(v) -> str:
    if isinstance(v, np.ndarray):
        if v.ndim == 0:
            return _fmt(v.item())
        return "(" + ", ".join(_fmt(x) for x in v.tolist()) + ")"
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.6g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, str):
        return v if v else '""'
    if v is None:
        return "none"
    return str(v)


def _type_name(v) -> str:
    return type(v).__name__


def describe_difference(va, vb, *, rtol: float = RTOL, atol: float = ATOL) -> str | None:
    """None when ``va`` and ``vb`` are equal, else what differs, in a few words.

    Float data compares within tolerance, everything else exactly.
    Dictionaries (customData) compare key by key.
    """
    if va is None or vb is None:
        return None if va is None and vb is None else f"{_fmt(va)} vs {_fmt(vb)}"
    if type(va) is type(vb):
        try:  # exact equality first: one C++ compare for Vt arrays, the common case
            if va == vb:
                return None
        except (TypeError, ValueError, RuntimeError):
            pass
    if isinstance(va, dict) and isinstance(vb, dict):
        return _dict_difference(va, vb, "", rtol=rtol, atol=atol)
    if type(va) is not type(vb):
        return f"{_fmt(va)} ({_type_name(va)}) vs {_fmt(vb)} ({_type_name(vb)})"
    na, nb = _numeric(va), _numeric(vb)
    if na is None or nb is None:
        return None if va == vb else f"{_fmt(va)} vs {_fmt(vb)}"
    if na.shape != nb.shape:
        if na.ndim >= 1 and nb.ndim >= 1 and na.shape[1:] == nb.shape[1:]:
            return f"lengths differ: {na.shape[0]} vs {nb.shape[0]}"
        return f"shapes differ: {na.shape} vs {nb.shape}"
    if np.array_equal(na, nb):  # the common case, one pass
        return None
    if na.dtype.kind == "f" or nb.dtype.kind == "f":
        bad = ~np.isclose(na, nb, rtol=rtol, atol=atol, equal_nan=True)
    else:
        bad = na != nb
    if na.ndim == 0:
        return None if not bad else f"{_fmt(na)} vs {_fmt(nb)}"
    rows = bad.reshape(bad.shape[0], -1).any(axis=1)  # (N,): element i of an array of vectors
    where = np.flatnonzero(rows)
    if where.size == 0:
        return None
    i = int(where[0])
    more = f" (and {where.size - 1} more)" if where.size > 1 else ""
    return f"values differ at index {i}: {_fmt(na[i])} vs {_fmt(nb[i])}{more}"


def _dict_difference(va: dict, vb: dict, prefix: str, *, rtol: float, atol: float) -> str | None:
    """The first differing key of two (nested) dictionaries, named 'outer:inner'."""
    for key in list(va) + [k for k in vb if k not in va]:
        name = f"{prefix}{key}"
        if key not in vb:
            return f"key '{name}' only in A"
        if key not in va:
            return f"key '{name}' only in B"
        a, b = va[key], vb[key]
        if isinstance(a, dict) and isinstance(b, dict):
            d = _dict_difference(a, b, f"{name}:", rtol=rtol, atol=atol)
            if d is not None:
                return d
            continue
        d = describe_difference(a, b, rtol=rtol, atol=atol)
        if d is not None:
            return f"key '{name}': {d}"
    return None
