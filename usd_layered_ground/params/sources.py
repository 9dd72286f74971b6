"""Where parameters come from and how they merge: presets, parameter files,
the stage's sources and flags, weakest first; then the auto values resolved
for a bake."""

from __future__ import annotations

import dataclasses
import tomllib
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from ..errors import ParameterError
from .check import check_source, validate, where
from .lengths import parse_length
from .specs import ALIASES, SPEC_BY_NAME, SPECS, Params, Source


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
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ParameterError(f"parameter file @{path}@ does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError(f"cannot read parameter file @{path}@: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"parameter file @{path}@ is not valid TOML: {exc}") from None
    return _file_relative(_check_keys(data, f"parameter file @{path}@"), path.parent)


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
    """``data`` keyed by parameter name: each alias (:data:`ALIASES`) renamed to
    its parameter. Raises for an unknown key, or a parameter given under both of
    its spellings. A value of None is "not given" and never conflicts."""
    unknown = sorted(set(data) - set(SPEC_BY_NAME) - set(ALIASES))
    if unknown:
        raise ParameterError(
            f"{where}: unknown parameter(s) {', '.join(unknown)}; "
            f"known: {', '.join(SPEC_BY_NAME)} (or an attribute's name in snake_case: "
            f"{', '.join(ALIASES)})")
    out = {k: v for k, v in data.items() if k not in ALIASES}
    for alias, name in ALIASES.items():
        if data.get(alias) is None:
            continue
        if out.get(name) is not None:
            raise ParameterError(f"{where}: {name} and {alias} are the same parameter "
                                 f"({SPEC_BY_NAME[name].usd}); give one")
        out[name] = data[alias]
    return out


def merge(*sources: Source) -> Params:
    """Merge ``(origin, values)`` sources weakest first, then validate.

    The preset named by the strongest source that names one is applied just
    above the defaults, whichever source named it. A value of None means "not
    given" and is skipped. A key may be a parameter's name or its alias
    (:data:`ALIASES`).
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
    Returns a copy whose ``cell`` and ``spacing`` are floats in stage units
    and whose ``rectangle`` is set.
    """
    if p.cell is not None:
        cell = parse_length(p.cell, meters_per_unit, what="cell")
    else:
        cell = max(size) / p.resolution
    spacing = parse_length(p.spacing, meters_per_unit, what="spacing") if p.spacing is not None else cell
    return replace(p, cell=cell, spacing=spacing, rectangle=tuple(float(x) for x in rectangle))


def replace(p: Params, **changes: Any) -> Params:
    q = dataclasses.replace(p, **changes)
    q.origin = dict(p.origin)
    return q
