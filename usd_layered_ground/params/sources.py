"""Where parameters come from and how they merge: presets, parameter files,
the stage's sources and flags, weakest first; then the auto values resolved
for a bake."""

from __future__ import annotations

import dataclasses
import sys
import tomllib
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from ..errors import ParameterError, RenamedWarning
from .check import check_source, validate, where
from .lengths import parse_length
from .specs import RENAMED, SPEC_BY_NAME, SPECS, Params, Source


@dataclass
class ParamSources:
    """Parameter sources on either side of the input stage's own values.

    ``below`` (a parameter file) is weaker than the ground prim's authored
    ``layeredGround:*`` attributes, ``above`` (the command line) stronger; the
    defaults and the preset sit under everything. Sources run weakest first.
    """

    below: list[Source] = field(default_factory=list)
    above: list[Source] = field(default_factory=list)

    def merge(self, stage: list[Source] = ()) -> "Params":
        """Merge with the stage's sources between ``below`` and ``above``, and validate."""
        return merge(*self.below, *stage, *self.above)


def preset_names() -> list[str]:
    files = resources.files("usd_layered_ground") / "presets"
    return sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml"))


def load_preset(name: str) -> dict[str, Any]:
    names = preset_names()
    if name not in names:
        raise ParameterError(f"unknown preset {name!r}; known presets: {', '.join(names)}")
    text = (resources.files("usd_layered_ground") / "presets" / f"{name}.toml").read_text()
    return _check_keys(tomllib.loads(text), f"preset {name}")


def load_params_file(path: str | Path) -> dict[str, Any]:
    """The values of the parameter file ``path``, keyed by parameter name (a deprecated
    key renamed, silently: :func:`read_params_file` names them)."""
    return read_params_file(path)[0]


def read_params_file(path: str | Path) -> tuple[dict[str, Any], list[str]]:
    """The values of the parameter file ``path``, keyed by parameter name, and the
    deprecated keys it used (:data:`RENAMED`), for the caller's warning."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ParameterError(f"parameter file @{path}@ does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError(f"cannot read parameter file @{path}@: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"parameter file @{path}@ is not valid TOML: {exc}") from None
    values = _file_relative(_check_keys(data, f"parameter file @{path}@"), path.parent)
    return values, [k for k in data if k in RENAMED]


def _file_relative(values: dict[str, Any], folder: Path) -> dict[str, Any]:
    """``values`` with each relative file path (an ``asset`` parameter: restHeightField) taken
    from ``folder``, the parameter file's, as USD resolves an asset path from the layer that
    authors it: ``../hf.toml`` naming ``maps/h.exr`` gives ``../maps/h.exr``. A path given
    as a flag or keyword stays relative to the current folder."""
    try:
        here = folder.samefile(".")
    except OSError:
        here = False
    if here:  # as given: relative to the current folder is relative to the file's
        return values
    out = dict(values)
    for name, value in values.items():
        if SPEC_BY_NAME[name].kind == "asset" and isinstance(value, str) and value \
                and not Path(value).is_absolute():
            out[name] = str(folder / value)
    return out


def _check_keys(data: dict[str, Any], where: str) -> dict[str, Any]:
    """``data`` keyed by parameter name: each deprecated spelling (:data:`RENAMED`)
    renamed, silently (:func:`renamed` finds them, for the caller's warning). Raises for
    an unknown key, or a parameter given under both of its spellings. A value of None
    is "not given" and never conflicts."""
    unknown = sorted(set(data) - set(SPEC_BY_NAME) - set(RENAMED))
    if unknown:
        raise ParameterError(
            f"{where}: unknown parameter(s) {', '.join(unknown)}; "
            f"known: {', '.join(SPEC_BY_NAME)} (each its attribute's name in snake_case)")
    out = {k: v for k, v in data.items() if k not in RENAMED}
    for old, name in RENAMED.items():
        if data.get(old) is None:
            continue
        if out.get(name) is not None:
            raise ParameterError(f"{where}: {name} and {old} are the same parameter "
                                 f"({SPEC_BY_NAME[name].usd}); give one ({old} is its old name)")
        out[name] = data[old]
    return out


def renamed(keys, where: str, *, flags: bool = False) -> list[str]:
    """The warnings that ``keys`` (parameter keys, or flags' names without their dashes
    when ``flags``) owe for their deprecated spellings, one per old name used, each
    naming the new one: "parameter file @p.toml@: layers is deprecated, use
    layer_count (layeredGround:layerCount)". The caller, the command line or the API,
    issues them as :class:`~usd_layered_ground.errors.RenamedWarning`."""
    out = []
    for key in keys:
        new = RENAMED.get(key)
        if new is None:
            continue
        spec = SPEC_BY_NAME[new]
        if flags:
            out.append(f"--{key} is deprecated, use {spec.flag} ({spec.usd})")
        else:
            out.append(f"{where}: {key} is deprecated, use {new} ({spec.usd})")
    return out


def warn_renamed(keys, where: str, *, flags: bool = False) -> None:
    """Issue :func:`renamed`'s warnings as :class:`~usd_layered_ground.errors.RenamedWarning`:
    for the command line and the API, which call it where a user's spelling arrives. Each
    names the first caller outside this package, the line that spelled it."""
    messages = renamed(keys, where, flags=flags)
    if not messages:
        return
    package = str(Path(__file__).resolve().parents[1])
    frame, level = sys._getframe(1), 2
    while frame is not None and str(Path(frame.f_code.co_filename).resolve()).startswith(package):
        frame, level = frame.f_back, level + 1
    for message in messages:
        warnings.warn(message, RenamedWarning, stacklevel=level)


def merge(*sources: Source) -> Params:
    """Merge ``(origin, values)`` sources weakest first, then validate.

    The preset named by the strongest source that names one is applied just
    above the defaults, whichever source named it. A value of None means "not
    given" and is skipped. A key may be a parameter's name or its deprecated
    spelling (:data:`RENAMED`), taken without a warning here: the command line and
    the API warn where a user's spelling arrives (:func:`warn_renamed`).
    """
    sources = tuple((origin, _check_keys(values, origin)) for origin, values in sources)
    for origin, values in sources:
        check_source(origin, values)
    preset = "mud"
    preset_origin = "default"
    for origin, values in sources:
        if values.get("preset") is not None:
            preset, preset_origin = values["preset"], origin
    names = preset_names()
    if preset not in names:
        raise ParameterError(f"{where(preset_origin, 'preset')}: unknown preset {preset!r}; "
                             f"known presets: {', '.join(names)}")
    preset_values = load_preset(preset)
    p = Params()
    p.origin = {s.name: "default" for s in SPECS}
    for origin, values in (("preset " + preset, preset_values), *sources):
        for key, value in values.items():
            if value is None:
                continue
            setattr(p, key, value)
            p.origin[key] = origin
    p.preset = preset
    p.origin["preset"] = preset_origin
    validate(p)
    _warn_if_preset_is_moot(p, preset, preset_origin, preset_values)
    _warn_if_file_is_moot(p, sources)
    return p


def _warn_if_file_is_moot(p: Params, sources) -> None:
    """Warn when the stage's authored attributes override a parameter file's
    values: they rank above it, and a user may expect the file to win."""
    for origin, values in sources:
        if not origin.startswith("parameter file"):
            continue
        hidden = [k for k, v in values.items() if v is not None
                  and p.origin.get(k, "").startswith("attribute ")]
        if hidden:
            prims = sorted({p.origin[k].split(" ", 1)[1].split(">", 1)[0] + ">" for k in hidden})
            which = "it" if len(hidden) == 1 else "them"
            warnings.warn(f"{', '.join(hidden)} from {origin} not used: the stage authors {which} on "
                          f"{', '.join(prims)}, which ranks above a parameter file (a flag ranks above "
                          f"both)", stacklevel=3)


def _warn_if_preset_is_moot(p: Params, preset: str, origin: str, values: dict[str, Any]) -> None:
    """Warn when a preset chosen from one source is overridden in full by others:
    e.g. --preset on a stage that authors every value (``usdlayer init``'s)."""
    overriders = {p.origin[k] for k in values}
    if origin == "default" or not values or f"preset {preset}" in overriders:
        return

    def level(o: str) -> str:
        return "attribute" if o.startswith("attribute ") else o

    if all(level(o) == level(origin) for o in overriders):
        return  # the preset's own source sets every value too: nothing is hidden
    def short(o: str) -> str:  # attribute </World/Ground>.layeredGround:x -> its prim's attributes
        return f"the attributes of {o.split(' ', 1)[1].split('>', 1)[0]}>" if level(o) == "attribute" else o

    others = sorted({short(o) for o in overriders if level(o) != level(origin)})
    warnings.warn(f"preset {preset} from {origin} sets no value: {' and '.join(others)} give all of "
                  f"{', '.join(values)}", stacklevel=3)


def resolve(p: Params, *, size: tuple[float, float], meters_per_unit: float,
            rectangle: tuple[float, float, float, float]) -> Params:
    """The parameters a bake uses, with the auto values made explicit.

    size : (width, depth) of the ground rectangle, stage units.
    rectangle : the rectangle used, in the stage's convention (see its spec).
    Returns a copy whose ``cell_size`` and ``layer_spacing`` are floats in stage
    units and whose ``rectangle`` is set.
    """
    if p.cell_size is not None:
        cell_size = parse_length(p.cell_size, meters_per_unit, what="cell_size")
    else:
        cell_size = max(size) / p.resolution
    spacing = (parse_length(p.layer_spacing, meters_per_unit, what="layer_spacing")
               if p.layer_spacing is not None else cell_size)
    return replace(p, cell_size=cell_size, layer_spacing=spacing,
                   rectangle=tuple(float(x) for x in rectangle))


def replace(p: Params, **changes: Any) -> Params:
    q = dataclasses.replace(p, **changes)
    q.origin = dict(p.origin)
    return q
