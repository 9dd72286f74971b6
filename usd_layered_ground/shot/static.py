"""Whether a mesh stands still: by its values, not by whether it has time samples.

A DCC's export often samples everything at every frame, a ground that never
moves included. :func:`first_change` tells a mesh whose points and transforms
(its own and its ancestors') hold one value at every sample from one that
moves, and names the attribute and the time where it first does.
"""

from __future__ import annotations

from pxr import Usd, UsdGeom


def _first_change(attr: Usd.Attribute) -> tuple[float, float] | None:
    """The two sample times between which ``attr`` first changes (the last sample that
    holds its first value, and the next); None when every sample holds one value."""
    if not attr or not attr.ValueMightBeTimeVarying():
        return None
    times = attr.GetTimeSamples()
    first = attr.Get(times[0]) if times else None
    for before, t in zip(times, times[1:]):
        if attr.Get(t) != first:
            return before, t
    return None


def first_change(prim: Usd.Prim) -> tuple[Usd.Attribute, tuple[float, float]] | None:
    """The attribute that first moves ``prim`` (a Mesh), with the sample times between
    which it does: its points, or an xform op of it or of an ancestor; None when it stands
    still."""
    attrs = [UsdGeom.Mesh(prim).GetPointsAttr()]
    p = prim
    while p and not p.IsPseudoRoot():
        xf = UsdGeom.Xformable(p)
        if xf and xf.TransformMightBeTimeVarying():
            attrs += [op.GetAttr() for op in xf.GetOrderedXformOps()]
        p = p.GetParent()
    for attr in attrs:
        t = _first_change(attr)
        if t is not None:
            return attr, t
    return None
