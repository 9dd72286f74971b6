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
from pathlib import PurePosixPath

import numpy as np
from pxr import Sdf, Tf

from .errors import InputError, tf_reason

#: Default tolerances, shared with the CLI: float32 samples of one bake
#: repeated agree exactly, so these only absorb platform rounding.
RTOL = 1e-6
ATOL = 1e-6
#: Difference lines kept by default.
LIMIT = 10
#: Time-sample lists longer than this are summarised in messages.
_SHOW_TIMES = 8
#: Attribute fields compared on their own, not as plain metadata.
_ATTRIBUTE_FIELDS = frozenset(("default", "timeSamples", "typeName"))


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


def open_root_layer(path: str | os.PathLike) -> Sdf.Layer:
    """Open a file's root layer alone, fresh from disk, without composing it.

    The layer is opened anonymously, so a layer of the same file already held
    (and maybe edited) elsewhere in the process is not reused.

    Raises InputError, naming the file, when it is missing or unreadable.
    """
    path = check_readable(path)
    try:
        layer = Sdf.Layer.OpenAsAnonymous(path)
    except Tf.ErrorException as exc:
        raise InputError(f"cannot open @{path}@: {tf_reason(exc)}") from None
    if layer is None:
        raise InputError(f"cannot open @{path}@: not a USD layer (expected .usda, .usdc or .usd)")
    return layer


def check_readable(path: str | os.PathLike) -> str:
    """The path as text, once it names a file; InputError naming it otherwise."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError(f"cannot open @{path}@: no such file")
    if os.path.isdir(path):
        raise InputError(f"cannot open @{path}@: it is a directory")
    return path


def diff_files(a: str | os.PathLike, b: str | os.PathLike, *, rtol: float = RTOL, atol: float = ATOL,
               limit: int = LIMIT) -> DiffResult:
    """Compare the root layers of files ``a`` and ``b``.

    rtol, atol : tolerances for float-valued data (see ``numpy.isclose``).
    limit : keep at most this many difference lines; ``count`` counts them all.

    Raises InputError when either file cannot be opened.
    """
    la, lb = open_root_layer(a), open_root_layer(b)
    out = _Collector(limit)
    cmp = _Comparer(la, lb, rtol, atol, out)
    cmp.layer_metadata()
    cmp.prim(la.pseudoRoot, lb.pseudoRoot)
    return out.result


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


def _fmt_times(times: list[float]) -> str:
    return "[" + ", ".join(f"{t:g}" for t in times) + "]"


# ----------------------------------------------------------------------
# Spec walking


class _Comparer:
    def __init__(self, la: Sdf.Layer, lb: Sdf.Layer, rtol: float, atol: float, out: _Collector):
        self.la, self.lb = la, lb
        self.rtol, self.atol = rtol, atol
        self.out = out

    def differ(self, va, vb) -> str | None:
        return describe_difference(va, vb, rtol=self.rtol, atol=self.atol)

    def layer_metadata(self) -> None:
        ra, rb = self.la.pseudoRoot, self.lb.pseudoRoot
        keys_a = list(ra.ListInfoKeys())
        for key in keys_a + [k for k in rb.ListInfoKeys() if k not in keys_a]:
            if key == "subLayers":
                # Relative paths depend on where each bake was written: names only.
                va = [PurePosixPath(p).name for p in self.la.subLayerPaths]
                vb = [PurePosixPath(p).name for p in self.lb.subLayerPaths]
            elif key == "subLayerOffsets":  # GetInfo cannot convert this field
                va = [(o.offset, o.scale) for o in self.la.subLayerOffsets]
                vb = [(o.offset, o.scale) for o in self.lb.subLayerOffsets]
            else:
                va = ra.GetInfo(key) if ra.HasInfo(key) else None
                vb = rb.GetInfo(key) if rb.HasInfo(key) else None
            d = self.differ(va, vb)
            if d is not None:
                self.out.add(f"layer metadata {key} differs: {d}")

    def metadata(self, sa: Sdf.Spec, sb: Sdf.Spec, where: str, skip=frozenset()) -> None:
        keys_a, keys_b = sa.ListInfoKeys(), sb.ListInfoKeys()
        keys = keys_a if keys_a == keys_b else keys_a + [k for k in keys_b if k not in keys_a]
        for key in keys:
            if key in skip:
                continue
            va = sa.GetInfo(key) if sa.HasInfo(key) else None
            vb = sb.GetInfo(key) if sb.HasInfo(key) else None
            d = self.differ(va, vb)
            if d is not None:
                self.out.add(f"<{where}> {key} differs: {d}")

    def prim(self, pa: Sdf.PrimSpec, pb: Sdf.PrimSpec) -> None:
        if pa.path != Sdf.Path.absoluteRootPath:
            self.metadata(pa, pb, str(pa.path))
            self.properties(pa, pb)
        ca, cb = pa.nameChildren, pb.nameChildren
        names_a = list(ca.keys())
        set_a = set(names_a)
        names_b = list(cb.keys())
        set_b = set(names_b)
        for name in names_a:
            if name not in set_b:
                self.out.add(f"<{ca[name].path}>: prim only in A")
            else:
                self.prim(ca[name], cb[name])
        for name in names_b:
            if name not in set_a:
                self.out.add(f"<{cb[name].path}>: prim only in B")

    def properties(self, pa: Sdf.PrimSpec, pb: Sdf.PrimSpec) -> None:
        props_a, props_b = pa.properties, pb.properties
        names_a = list(props_a.keys())
        set_a = set(names_a)
        set_b = set(props_b.keys())
        for name in names_a:
            sa = props_a[name]
            kind = "attribute" if isinstance(sa, Sdf.AttributeSpec) else "relationship"
            if name not in set_b:
                self.out.add(f"<{sa.path}>: {kind} only in A")
                continue
            sb = props_b[name]
            if type(sa) is not type(sb):
                self.out.add(f"<{sa.path}>: {kind} in A, not in B")
                continue
            if isinstance(sa, Sdf.AttributeSpec):
                self.attribute(sa, sb)
            else:
                self.metadata(sa, sb, str(sa.path))
        for name in props_b.keys():
            if name not in set_a:
                sb = props_b[name]
                kind = "attribute" if isinstance(sb, Sdf.AttributeSpec) else "relationship"
                self.out.add(f"<{sb.path}>: {kind} only in B")

    def attribute(self, sa: Sdf.AttributeSpec, sb: Sdf.AttributeSpec) -> None:
        where = str(sa.path)
        if sa.typeName != sb.typeName:
            # Values of different types are not comparable: one line says it all.
            self.out.add(f"<{where}> type differs: {sa.typeName} vs {sb.typeName}")
            return
        self.metadata(sa, sb, where, skip=_ATTRIBUTE_FIELDS)
        has_a, has_b = sa.HasInfo("default"), sb.HasInfo("default")
        if has_a or has_b:
            d = self.differ(sa.default if has_a else None, sb.default if has_b else None)
            if d is not None:
                self.out.add(f"<{where}> default differs: {d}")
        self.time_samples(sa.path)

    def time_samples(self, path: Sdf.Path) -> None:
        ta = self.la.ListTimeSamplesForPath(path)
        tb = self.lb.ListTimeSamplesForPath(path)
        if not ta and not tb:
            return
        if ta != tb:
            if len(ta) <= _SHOW_TIMES and len(tb) <= _SHOW_TIMES:
                msg = f"A has {_fmt_times(ta)}, B has {_fmt_times(tb)}"
            else:
                sa, sb = set(ta), set(tb)
                only_a = sorted(sa - sb)
                only_b = sorted(sb - sa)
                parts = [f"A has {len(ta)}, B has {len(tb)}"]
                if only_a:
                    parts.append(f"only in A: {_fmt_times(only_a[:_SHOW_TIMES])}"
                                 + (" ..." if len(only_a) > _SHOW_TIMES else ""))
                if only_b:
                    parts.append(f"only in B: {_fmt_times(only_b[:_SHOW_TIMES])}"
                                 + (" ..." if len(only_b) > _SHOW_TIMES else ""))
                msg = "; ".join(parts)
            self.out.add(f"<{path}> time samples differ: {msg}")
            common = sorted(set(ta) & set(tb))
        else:
            common = ta
        for t in common:
            d = self.differ(self.la.QueryTimeSample(path, t), self.lb.QueryTimeSample(path, t))
            if d is not None:
                self.out.add(f"<{path}> at t={t:g}: {d}")
