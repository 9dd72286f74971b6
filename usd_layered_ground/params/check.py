"""Validation of a merged parameter set: every value checked, the first bad
one named with where it came from and what is allowed."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from ..errors import ParameterError
from .keyed import Keyed, ever_on
from .lengths import LENGTH_HINT, split_length
from .specs import SPEC_BY_NAME, SPECS, Spec

if TYPE_CHECKING:
    from .specs import Params


def _show(v: Any) -> str:
    """A value as a user would write it: lists in brackets, text quoted, true/false."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_show(x) for x in v) + "]"
    return repr(v)


def where(origin: str, name: str) -> str:
    """Where a value came from. An attribute names itself (prim and property);
    other origins are prefixed with the parameter's names."""
    if origin.startswith("attribute "):
        return origin
    return f"{name} ({SPEC_BY_NAME[name].usd}) from {origin}"


class _at_time:
    """Within it, a ParameterError names the time sample ``t`` at fault (None: a plain value)."""

    def __init__(self, t):
        self.t = t

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if self.t is not None and isinstance(exc, ParameterError) and " = " in str(exc):
            raise ParameterError(str(exc).replace(" = ", f" at time {self.t:g} = ", 1)) from None
        return False


def _fail(p: Params, name: str, msg: str) -> None:
    origin = p.origin.get(name, "default")
    raise ParameterError(f"{where(origin, name)} = {_show(getattr(p, name))}: {msg}")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_length(p: Params, spec: Spec, v: Any) -> None:
    """A length: a number in stage units or text with a unit; 0 (in any unit) is auto."""
    if v is None:
        return
    if isinstance(v, str):
        parsed = split_length(v)
        if parsed is None:
            _fail(p, spec.name, LENGTH_HINT)
        number = parsed[0]
    elif _is_number(v):
        number = float(v)
    else:
        _fail(p, spec.name, "must be a length > 0, or 0 for auto")
    if number < 0 or not math.isfinite(number):
        _fail(p, spec.name, "must be a length > 0, or 0 for auto")
    if number == 0:
        setattr(p, spec.name, None)
    elif not isinstance(v, str):
        setattr(p, spec.name, number)


def _check_list(p: Params, spec: Spec, v: Any) -> None:
    if isinstance(v, (str, bytes)):
        _fail(p, spec.name, "must be a list of numbers")
    try:
        seq = tuple(v)
    except TypeError:
        _fail(p, spec.name, "must be a list of numbers")
    if spec.kind == "ints":
        if not all(isinstance(x, int) and not isinstance(x, bool) or
                   (isinstance(x, float) and x.is_integer()) for x in seq):
            _fail(p, spec.name, "must be a list of whole numbers")
        seq = tuple(int(x) for x in seq)
    else:
        if not all(_is_number(x) for x in seq):
            _fail(p, spec.name, "must be a list of finite numbers")
        seq = tuple(float(x) for x in seq)
    setattr(p, spec.name, seq)
    if spec.each:
        lo, hi = spec.each
        bad = [x for x in seq if not lo <= x <= hi]
        if bad:
            _fail(p, spec.name, f"holds {_show(bad[0])}; each value must be {lo:g} to {hi:g}")


def _check_rect(p: Params, spec: Spec, v: Any) -> None:
    if v is None:
        return
    try:
        seq = tuple(v)
    except TypeError:
        seq = ()
    if len(seq) != 4 or not all(_is_number(x) for x in seq):
        _fail(p, spec.name, "must be 4 finite numbers: x min, y min, x max, y max")
    seq = tuple(float(x) for x in seq)
    if seq == (0.0, 0.0, 0.0, 0.0):
        setattr(p, spec.name, None)  # auto
        return
    if not (seq[2] > seq[0] and seq[3] > seq[1]):
        _fail(p, spec.name, "each max must exceed its min (x min, y min, x max, y max), or all "
                            "four 0 for auto")
    setattr(p, spec.name, seq)


def _check_value(p: Params, spec: Spec, v: Any) -> None:
    """Check and normalize one parameter's value ``v``."""
    if spec.kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, float) and v.is_integer():
                setattr(p, spec.name, int(v))
            else:
                _fail(p, spec.name, "must be a whole number")
    elif spec.kind == "float":
        if not _is_number(v):
            _fail(p, spec.name, "must be a finite number")
        setattr(p, spec.name, float(v))
    elif spec.kind == "bool":
        if not isinstance(v, bool):
            _fail(p, spec.name, "must be true or false")
    elif spec.kind == "str":
        if not isinstance(v, str) or (spec.choices and spec.name != "preset" and v not in spec.choices):
            _fail(p, spec.name, f"must be one of {', '.join(spec.choices)}")
    elif spec.kind == "length":
        _check_length(p, spec, v)
    elif spec.kind == "rect":
        _check_rect(p, spec, v)
    elif spec.kind == "path":
        if not isinstance(v, str) or (v and not v.startswith("/")):
            _fail(p, spec.name, "must be an absolute prim path such as /World/Terrain, or empty")
    elif spec.kind == "asset":
        if not isinstance(v, str):
            _fail(p, spec.name, "must be a file path, or empty")
    elif spec.kind in ("floats", "ints"):
        _check_list(p, spec, v)
    if spec.range and not (spec.range[0] <= getattr(p, spec.name) <= spec.range[1]):
        _fail(p, spec.name, f"must be {spec.range[0]:g} to {spec.range[1]:g}")


def check_source(origin: str, values: dict) -> None:
    """Check each value of one source on its own (its type and range), so a bad
    value is refused even where a stronger source outranks it."""
    for key, v in values.items():
        spec = SPEC_BY_NAME.get(key)
        if spec is None or v is None or isinstance(v, Keyed):
            continue  # (keyed values come from the stage, checked where they count)
        from .specs import Params

        scratch = Params()
        scratch.origin = {key: origin}
        setattr(scratch, key, v)
        _check_value(scratch, spec, v)


def validate(p: Params) -> None:
    """Check every value; raise :class:`ParameterError` naming the first bad one,
    where it came from, and what is allowed.

    Normalizes in place: whole floats to int, lists to tuples, lengths and
    rectangles of 0 to None (auto).
    """
    for spec in SPECS:
        v = getattr(p, spec.name)
        if isinstance(v, Keyed):
            # each sample checked (and normalized) as a value of its own
            samples = []
            for t, value in v.samples:
                setattr(p, spec.name, value)
                with _at_time(t):
                    _check_value(p, spec, value)
                samples.append((t, getattr(p, spec.name)))
            setattr(p, spec.name, Keyed(tuple(samples)))
            continue
        _check_value(p, spec, v)
    for name in ("ring_heights", "filter_sizes"):
        _check_ring_length(p, name)
    _check_refine(p)
    if p.rest_surface == "mesh" and not p.rest_mesh:
        _fail(p, "rest_surface", f"needs {SPEC_BY_NAME['rest_mesh'].usd} to target a mesh")
    if p.rest_surface == "heightField" and not p.rest_height_field:
        _fail(p, "rest_surface", f"needs {SPEC_BY_NAME['rest_height_field'].usd} to name an image")


def _check_ring_length(p: Params, name: str) -> None:
    """A list of one value per ring: as long as ``p.ring_count``, at every key."""
    v = getattr(p, name)
    bad = [(t, x) for t, x in v.samples if len(x) != p.ring_count] if isinstance(v, Keyed) else \
        ([(None, v)] if len(v) != p.ring_count else [])
    if bad:
        t, x = bad[0]
        setattr(p, name, x)  # the sample at fault, for the message
        with _at_time(t):
            _fail(p, name, f"has {len(x)} value{'s' * (len(x) != 1)} but ring_count = "
                           f"{p.ring_count} ({SPEC_BY_NAME['ring_count'].usd}, from "
                           f"{p.origin.get('ring_count', 'default')}); "
                           f"give one value per ring")


def check_own_rules(values: dict[str, Any], origins: dict[str, str], ground: Params) -> dict[str, Any]:
    """A collider's own rule parameters (``values`` by name, each from ``origins``, an
    attribute of the collider), checked as the ground's are: type and range, every key
    of a keyed one, ``ring_heights`` as long as the ground's ``ring_count``, and no
    conserve mode where the ground refines. Returns them normalized."""
    from .specs import Params

    p = Params(ring_count=ground.ring_count)
    p.origin = {**origins, "ring_count": ground.origin.get("ring_count", "default")}
    out = {}
    for name, v in values.items():
        spec = SPEC_BY_NAME[name]
        if isinstance(v, Keyed):
            samples = []
            for t, value in v.samples:
                setattr(p, name, value)
                with _at_time(t):
                    _check_value(p, spec, value)
                samples.append((t, getattr(p, name)))
            out[name] = Keyed(tuple(samples))
        else:
            setattr(p, name, v)
            _check_value(p, spec, v)
            out[name] = getattr(p, name)
        setattr(p, name, out[name])
    if "ring_heights" in out:
        _check_ring_length(p, "ring_heights")
    conserve = out.get("conserve", False)
    if ground.refine > 1 and ever_on(conserve):
        p.conserve = True  # (keyed: the key at fault)
        _fail(p, "conserve", f"refinement ({SPEC_BY_NAME['refine'].usd} {ground.refine}, from "
                             f"{ground.origin.get('refine', 'default')}) needs conserve false: author "
                             f"false, or set refine = 1")
    return out


def _check_refine(p: Params) -> None:
    """refine is 1, 2 or 4, and refines only what the fine top layer follows (core.refine):
    the rules of the carving grid, with nothing that moves matter after them."""
    if p.refine not in (1, 2, 4):
        _fail(p, "refine", "must be 1 (off), 2 or 4")
    if p.refine == 1:
        return
    keyed_on = ever_on(p.conserve)
    needs = {"holes": ("'opacity'", p.holes != "opacity", repr(p.holes)),
             "conserve": ("false", keyed_on, "true"),
             "refill": ("0", p.refill > 0, f"{p.refill:g}"),
             "settle_rate": ("0", p.settle_rate > 0 and p.repose_angle < 90, f"{p.settle_rate:g}"),
             "outline": ("'cells'", p.outline != "cells", repr(p.outline)),
             "accumulation_rate": ("0", ever_on(p.accumulation_rate),
                                   "keyed" if isinstance(p.accumulation_rate, Keyed) else f"{p.accumulation_rate:g}")}
    clashes = [f"{SPEC_BY_NAME[name].usd} {off} (not {now}, from {p.origin.get(name, 'default')})"
               for name, (off, clash, now) in needs.items() if clash]
    if clashes:
        _fail(p, "refine", f"refinement needs {'; '.join(clashes)}: set refine = 1, or change "
                           f"{'that' if len(clashes) == 1 else 'those'}")
