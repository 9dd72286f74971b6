"""The layeredGround schemas' values on a stage.

Read from the input's ground prim (``LayeredGroundAPI``) and colliders
(``LayeredGroundColliderAPI``); authored on a bake's ``/LayeredGround`` and by
``usdlayer init``.

Only authored values are read (``HasAuthoredValue``). The schema's fallbacks
are the parameter model's defaults anyway, and a reader without the plugin
sees no fallbacks at all, which is also why every value is authored on
output. Each value read is a parameter source of its own, named after its
attribute, so an error names the prim, the property and the value:
``attribute </World/Ground>.layeredGround:layerCount = 0: must be 1 to 1024``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterable

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from ..errors import ParameterError
from ..files import atomic_write
from ..params import COLLIDER_SPECS, SPEC_BY_USD, SPECS, Source, Spec
from ..params.keyed import Keyed
from . import tokens

_ENABLED = COLLIDER_SPECS[0]


def has_api(prim: Usd.Prim, name: str) -> bool:
    """Whether ``prim`` has the applied API schema ``name``, even when no plugin
    declares it (``Usd.Prim.HasAPI`` is then false)."""
    return name in prim.GetPrimTypeInfo().GetAppliedAPISchemas()


def schema_registered(name: str = tokens.GROUND_API) -> bool:
    """Whether USD's schema registry knows the API schema ``name``.

    This instantiates the schema registry: call it only once stages are in use.
    """
    return Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(name) is not None


def apply_api(prim: Usd.Prim, name: str) -> None:
    """Apply an API schema: through the registry when the plugin is loaded,
    else by name only (the file is the same)."""
    if schema_registered(name):
        prim.ApplyAPI(name)
    else:
        prim.AddAppliedSchema(name)


def _origin(prim: Usd.Prim, prop: str) -> str:
    return f"attribute <{prim.GetPath()}>.{prop}"


def _number(value: Any, single: bool) -> Any:
    """A Python number from USD. A float32 value becomes the shortest decimal that
    rounds to it, so 0.1f reads as 0.1 and equals 0.1 given as text or a flag."""
    if single and isinstance(value, float):
        return float(str(np.float32(value)))
    return value


def _read_attribute(attr: Usd.Attribute, origin: str, spec: Spec | None = None) -> Any:
    """The authored value of ``attr`` as a plain Python value; a :class:`Keyed`
    of its time samples for a keyable parameter that has some."""
    n = attr.GetNumTimeSamples()
    if n and spec is not None and spec.keyable:
        return Keyed(tuple((float(t), _plain(attr, attr.Get(t), origin)) for t in attr.GetTimeSamples()))
    if n:
        raise ParameterError(f"{origin} has {n} time sample{'s' * (n != 1)}; it shapes the grid or "
                             f"the bake, so it cannot be keyed: author a single value (keyable: "
                             f"{', '.join(s.usd.split(':')[1] for s in SPECS if s.keyable)})")
    return _plain(attr, attr.Get(), origin)


def _plain(attr: Usd.Attribute, value: Any, origin: str) -> Any:
    if value is None:
        raise ParameterError(f"{origin} has no value USD can read (its type is "
                             f"{attr.GetTypeName()})")
    type_name = attr.GetTypeName()
    single = type_name.scalarType in (Sdf.ValueTypeNames.Float, Sdf.ValueTypeNames.Half)
    if isinstance(value, Sdf.AssetPath):
        # an image beside the layer that names it: its resolved path, when it resolves
        return value.resolvedPath or value.path
    if isinstance(value, (str, bool, int, float)):
        return _number(value, single)
    try:
        return [_number(float(x) if not isinstance(x, (int, bool)) else x, single) for x in value]
    except TypeError:
        return str(value)


def read_ground_params(prim: Usd.Prim) -> list[Source]:
    """Every authored ``layeredGround:*`` value on the ground prim, one source each.

    Raises ParameterError for a property of the namespace that the schema does
    not declare (a typo would otherwise be ignored), an animated value, or a
    relationship with more than one target.
    """
    out: list[Source] = []
    for prop in prim.GetAuthoredProperties():
        name = prop.GetName()
        if not name.startswith(tokens.NAMESPACE + ":"):
            continue
        origin = _origin(prim, name)
        spec = SPEC_BY_USD.get(name)
        if spec is None:
            raise ParameterError(f"{origin} is not a {tokens.GROUND_API} property (misspelt?); "
                                 f"usdlayer bake --help lists them")
        if spec.kind == "path":
            if not isinstance(prop, Usd.Relationship):
                raise ParameterError(f"{origin} must be a relationship (rel {name} = </Path>)")
            rel = prop
            if not rel.HasAuthoredTargets():
                continue
            targets = rel.GetTargets()
            if len(targets) > 1:
                raise ParameterError(f"{origin} targets {len(targets)} prims "
                                     f"({', '.join(f'<{t}>' for t in targets)}); give one")
            out.append((origin, {spec.name: str(targets[0]) if targets else ""}))
            continue
        if not isinstance(prop, Usd.Attribute):
            raise ParameterError(f"{origin} must be an attribute of type {tokens.USD_TYPES[spec.kind]}")
        if not prop.HasAuthoredValue():
            continue
        out.append((origin, {spec.name: _read_attribute(prop, origin, spec)}))
    return out


def collider_enabled(prim: Usd.Prim) -> bool | None:
    """``layeredGround:enabled`` of a prim: its authored value, True when
    ``LayeredGroundColliderAPI`` is applied without one, None when neither."""
    attr = prim.GetAttribute(_ENABLED.usd)
    if attr and attr.HasAuthoredValue():
        origin = _origin(prim, _ENABLED.usd)
        if attr.GetNumTimeSamples():  # keyed: a collider wherever one key enables it
            keys = [attr.Get(t) for t in attr.GetTimeSamples()]
            if not all(isinstance(v, bool) for v in keys):
                raise ParameterError(f"{origin}: every key must be true or false")
            return any(keys)
        value = _read_attribute(attr, origin)
        if not isinstance(value, bool):
            raise ParameterError(f"{origin} = {value!r}: must be true or false")
        return value
    if has_api(prim, tokens.COLLIDER_API):
        return bool(_ENABLED.default)
    return None


def enabled_keys(prim: Usd.Prim) -> Usd.Attribute | None:
    """The keyed ``layeredGround:enabled`` that switches a collider on and off over
    the shot: the nearest one on the prim or an ancestor, or None."""
    p = prim
    while p and not p.IsPseudoRoot():
        attr = p.GetAttribute(_ENABLED.usd)
        if attr and attr.HasAuthoredValue():
            return attr if attr.GetNumTimeSamples() else None
        p = p.GetParent()
    return None


_RULES = {s.usd: s for s in COLLIDER_SPECS[1:]}  # a collider's own rule parameters


def collider_rules(prim: Usd.Prim) -> dict[str, tuple[str, Any]]:
    """A collider's own rule parameters (``LayeredGroundColliderAPI``'s but ``enabled``), by
    name: (origin, value or :class:`Keyed`), each from the nearest of the prim and its
    ancestors that has the API and authors it (only authored values count: never the
    schema's fallback). Empty when none is authored. Raises ParameterError, in one line,
    for any ``layeredGround:*`` property of the prim or an ancestor (but the ground's, with
    ``LayeredGroundAPI``) that a bake would otherwise ignore: a rule parameter where the API
    is not applied, a parameter only the ground has (``refill``, ``ringCount``), or a name
    that is none of them (misspelt)."""
    out: dict[str, tuple[str, Any]] = {}
    own = ", ".join(s.usd.split(":", 1)[1] for s in _RULES.values())
    p = prim
    while p and not p.IsPseudoRoot():
        if has_api(p, tokens.GROUND_API):  # (a ground prim's parameters are its own)
            p = p.GetParent()
            continue
        api = has_api(p, tokens.COLLIDER_API)
        for attr in p.GetAuthoredPropertiesInNamespace(tokens.NAMESPACE):
            name = attr.GetName()
            if name == COLLIDER_SPECS[0].usd:  # enabled: read where the collider is found
                continue
            spec = _RULES.get(name)
            origin = _origin(p, name)
            if spec is None:
                ground = SPEC_BY_USD.get(name)
                if ground is not None:
                    raise ParameterError(f"{origin} is a parameter of the ground ({tokens.GROUND_API}), not of a "
                                         f"collider: author it on the ground prim; a collider's own are {own}")
                raise ParameterError(f"{origin} is not a {tokens.COLLIDER_API} property (misspelt?); a collider's "
                                     f"own are enabled, {own}")
            if not isinstance(attr, Usd.Attribute) or not attr.HasAuthoredValue():
                continue
            if not api:
                raise ParameterError(f"{origin} is authored on a {'collider' if p == prim else 'group'} without "
                                     f"{tokens.COLLIDER_API}, so it would be ignored: apply the API to <{p.GetPath()}>")
            if spec.name not in out:
                out[spec.name] = (origin, _read_attribute(attr, origin, spec))
        p = p.GetParent()
    return out


def _usd_value(spec: Spec, value: Any) -> Any:
    if spec.kind == "length":
        return 0.0 if value is None else float(value)  # 0: auto
    if spec.kind == "rect":
        return Gf.Vec4d(*(value if value is not None else (0.0, 0.0, 0.0, 0.0)))
    if spec.kind == "floats":
        return Vt.FloatArray(list(value))
    if spec.kind == "ints":
        return Vt.IntArray([int(x) for x in value])
    if spec.kind == "asset":
        return Sdf.AssetPath(value)
    return value


def _author(prim: Usd.Prim, spec: Spec, value: Any, *, doc: bool) -> None:
    if spec.kind == "path":
        rel = prim.CreateRelationship(spec.usd, custom=False)
        rel.SetTargets([Sdf.Path(value)] if value else [])
        if doc:
            rel.SetDocumentation(spec.doc)
        return
    attr = prim.CreateAttribute(spec.usd, Sdf.ValueTypeNames.Find(tokens.USD_TYPES[spec.kind]),
                                custom=False,
                                variability=Sdf.VariabilityVarying if spec.keyable else Sdf.VariabilityUniform)
    if doc:
        # For readers without the plugin: the file documents itself.
        attr.SetDocumentation(spec.doc)
    if isinstance(value, Keyed):
        for t, v in value.samples:
            attr.Set(_usd_value(spec, v), t)
    else:
        attr.Set(_usd_value(spec, value))


def author_ground_params(prim: Usd.Prim, values: dict[str, Any], *, doc: bool = True) -> None:
    """Apply LayeredGroundAPI to ``prim`` and author each parameter in ``values``
    (keyed by parameter name, in SPECS order; lengths in stage units, None for
    auto). A bake and ``usdlayer init`` pass every parameter. A key that names no
    parameter (a deprecated spelling among them: docs/names.md) is a ValueError."""
    unknown = sorted(set(values) - {spec.name for spec in SPECS})
    if unknown:
        raise ValueError(f"not parameter names: {', '.join(unknown)}")
    apply_api(prim, tokens.GROUND_API)
    for spec in SPECS:
        if spec.name in values:
            _author(prim, spec, values[spec.name], doc=doc)


def author_collider_api(prim: Usd.Prim, *, enabled: bool = True, doc: bool = True) -> None:
    """Apply LayeredGroundColliderAPI to ``prim`` with ``enabled`` authored."""
    apply_api(prim, tokens.COLLIDER_API)
    _author(prim, _ENABLED, enabled, doc=doc)


def write_init_stage(out: str | os.PathLike, scene, values: dict[str, Any],
                     colliders: Iterable[str]) -> None:
    """Write ``usdlayer init``'s stage: it sublayers the input by a relative
    path, copies the stage metadata a sublayer cannot carry, applies
    LayeredGroundAPI with every value in ``values`` to the ground prim (an
    ``over``) and LayeredGroundColliderAPI to each collider.

    The stage is written beside ``out`` and moved into place when complete.
    """
    out = Path(out)
    partial = out.with_name(f"{out.stem}.partial{out.suffix}")
    if partial.exists():
        partial.unlink()
    with atomic_write(out, temp=partial):
        layer = Sdf.Layer.CreateNew(str(partial))
        if layer is None:
            raise OSError(f"cannot create @{partial}@")
        rel = os.path.relpath(os.path.abspath(scene.path), os.path.abspath(out.parent))
        layer.subLayerPaths.append(Path(rel).as_posix())
        src = scene.stage
        src_root = src.GetRootLayer()
        if src_root.HasDefaultPrim():
            layer.defaultPrim = src_root.defaultPrim
        stage = Usd.Stage.Open(layer)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(src))
        UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(src))
        stage.SetTimeCodesPerSecond(src.GetTimeCodesPerSecond())
        stage.SetFramesPerSecond(src.GetFramesPerSecond())
        if src.HasAuthoredTimeCodeRange():
            stage.SetStartTimeCode(src.GetStartTimeCode())
            stage.SetEndTimeCode(src.GetEndTimeCode())
        author_ground_params(stage.OverridePrim(scene.ground.path), values)
        for path in colliders:
            author_collider_api(stage.OverridePrim(path))
        layer.Save()
        del stage
