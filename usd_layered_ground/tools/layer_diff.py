"""Walking two root layers side by side, spec by spec and sample by sample,
for ``usdlayer diff`` (see :mod:`usd_layered_ground.tools.diff`, which compares the
values and says what the command compares)."""

from __future__ import annotations

from pathlib import PurePosixPath
from typing import Callable

from pxr import Sdf

#: Compares two values: None when equal, else what differs, in a few words.
Differ = Callable[[object, object], "str | None"]
#: Time-sample lists longer than this are summarised in messages.
_SHOW_TIMES = 8
#: Attribute fields compared on their own, not as plain metadata.
_ATTRIBUTE_FIELDS = frozenset(("default", "timeSamples", "typeName"))


def compare_layers(la: Sdf.Layer, lb: Sdf.Layer, differ: Differ, add: Callable[[str], None]) -> None:
    """Compare layers A and B: their metadata, then every prim and property spec,
    default and time sample; each difference is passed to ``add`` as one line in USD
    notation, each pair of values compared with ``differ``."""
    cmp = _Comparer(la, lb, differ, add)
    cmp.layer_metadata()
    cmp.prim(la.pseudoRoot, lb.pseudoRoot)


def _fmt_times(times: list[float]) -> str:
    return "[" + ", ".join(f"{t:g}" for t in times) + "]"


class _Comparer:
    def __init__(self, la: Sdf.Layer, lb: Sdf.Layer, differ: Differ, add: Callable[[str], None]):
        self.la, self.lb = la, lb
        self.differ = differ
        self.add = add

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
                self.add(f"layer metadata {key} differs: {d}")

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
                self.add(f"<{where}> {key} differs: {d}")

    def prim(self, pa: Sdf.PrimSpec, pb: Sdf.PrimSpec) -> None:
        if pa.path != Sdf.Path.absoluteRootPath:
            self.metadata(pa, pb, str(pa.path))
            self.properties(pa, pb)
            self.variants(pa, pb)
        ca, cb = pa.nameChildren, pb.nameChildren
        names_a = list(ca.keys())
        set_a = set(names_a)
        names_b = list(cb.keys())
        set_b = set(names_b)
        for name in names_a:
            if name not in set_b:
                self.add(f"<{ca[name].path}>: prim only in A")
            else:
                self.prim(ca[name], cb[name])
        for name in names_b:
            if name not in set_a:
                self.add(f"<{cb[name].path}>: prim only in B")

    def variants(self, pa: Sdf.PrimSpec, pb: Sdf.PrimSpec) -> None:
        """Every variant of every variant set, compared as prims."""
        sets_a, sets_b = pa.variantSets, pb.variantSets
        for name in list(sets_a.keys()) + [n for n in sets_b.keys() if n not in sets_a]:
            va = sets_a[name].variants if name in sets_a else {}
            vb = sets_b[name].variants if name in sets_b else {}
            for v in list(va.keys()) + [n for n in vb.keys() if n not in va]:
                if v not in vb:
                    self.add(f"<{va[v].primSpec.path}>: variant only in A")
                elif v not in va:
                    self.add(f"<{vb[v].primSpec.path}>: variant only in B")
                else:
                    self.prim(va[v].primSpec, vb[v].primSpec)

    def properties(self, pa: Sdf.PrimSpec, pb: Sdf.PrimSpec) -> None:
        props_a, props_b = pa.properties, pb.properties
        names_a = list(props_a.keys())
        set_a = set(names_a)
        set_b = set(props_b.keys())
        for name in names_a:
            sa = props_a[name]
            kind = "attribute" if isinstance(sa, Sdf.AttributeSpec) else "relationship"
            if name not in set_b:
                self.add(f"<{sa.path}>: {kind} only in A")
                continue
            sb = props_b[name]
            if type(sa) is not type(sb):
                self.add(f"<{sa.path}>: {kind} in A, not in B")
                continue
            if isinstance(sa, Sdf.AttributeSpec):
                self.attribute(sa, sb)
            else:
                self.metadata(sa, sb, str(sa.path))
        for name in props_b.keys():
            if name not in set_a:
                sb = props_b[name]
                kind = "attribute" if isinstance(sb, Sdf.AttributeSpec) else "relationship"
                self.add(f"<{sb.path}>: {kind} only in B")

    def attribute(self, sa: Sdf.AttributeSpec, sb: Sdf.AttributeSpec) -> None:
        where = str(sa.path)
        if sa.typeName != sb.typeName:
            # Values of different types are not comparable: one line says it all.
            self.add(f"<{where}> type differs: {sa.typeName} vs {sb.typeName}")
            return
        self.metadata(sa, sb, where, skip=_ATTRIBUTE_FIELDS)
        has_a, has_b = sa.HasInfo("default"), sb.HasInfo("default")
        if has_a or has_b:
            d = self.differ(sa.default if has_a else None, sb.default if has_b else None)
            if d is not None:
                self.add(f"<{where}> default differs: {d}")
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
            self.add(f"<{path}> time samples differ: {msg}")
            common = sorted(set(ta) & set(tb))
        else:
            common = ta
        for t in common:
            d = self.differ(self.la.QueryTimeSample(path, t), self.lb.QueryTimeSample(path, t))
            if d is not None:
                self.add(f"<{path}> at t={t:g}: {d}")
