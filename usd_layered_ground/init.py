"""``usdlayer init``: a stage whose ground prim carries every parameter.

The new stage sublayers the input and holds only overs: LayeredGroundAPI on
the ground prim, with every parameter authored, and LayeredGroundColliderAPI
on each collider a bake would detect. An artist tweaks the values in a DCC;
``usdlayer bake`` of the new stage then needs no flags.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .bake import Baker, BakeRequest
from .params import Params, ParamSources, parse_length
from .usdio import parameters as param_io


@dataclass
class InitResult:
    ground: str  #: path of the ground prim
    colliders: list[str] = field(default_factory=list)  #: paths given LayeredGroundColliderAPI
    params: Params | None = None  #: the values authored (auto lengths still auto)


def init_stage(input: str, output: str, params: ParamSources | None = None, *,
               ground: str | None = None, overwrite: bool = False) -> InitResult:
    """Write ``output``: see the module docstring.

    params : sources of the values to author; the input's own authored
        attributes sit between their ``below`` and ``above``, as in a bake.

    Everything a bake checks before its first frame is checked first (output
    path, ground, parameters, colliders), so the stage written is one that
    bakes. Raises the same errors as :class:`usd_layered_ground.bake.Baker`.
    """
    baker = Baker(BakeRequest(input, output, params or ParamSources(), ground=ground,
                              overwrite=overwrite))
    merged = baker.merged
    values = merged.values()
    for name in ("cell", "spacing"):  # unit suffixes from a parameter file: to stage units
        if isinstance(values[name], str):
            values[name] = parse_length(values[name], baker.scene.meters_per_unit, what=name)
    colliders = [c.path for c in baker.colliders]
    param_io.write_init_stage(output, baker.scene, values, colliders)
    return InitResult(baker.scene.ground.path, colliders, merged)
