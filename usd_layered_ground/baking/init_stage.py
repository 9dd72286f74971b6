"""``usdlayer init``: a stage whose ground prim carries every parameter.

The new stage sublayers the input and holds only overs: LayeredGroundAPI on
the ground prim, with every parameter authored, and LayeredGroundColliderAPI
on each collider a bake would detect. An artist tweaks the values in a DCC;
``usdlayer bake`` of the new stage then needs no flags.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from ..params import SPECS, Params, ParamSources, parse_length
from ..shot.read import read_input
from ..usd import parameters as param_io
from .memory import MEMORY_FRACTION, available_memory, memory_estimate
from .output_checks import check_output


@dataclass
class InitResult:
    ground: str  #: path of the ground prim
    colliders: list[str] = field(default_factory=list)  #: paths given LayeredGroundColliderAPI
    params: Params | None = None  #: the values authored (auto lengths still auto)


def init_stage(input: str, output: str, params: ParamSources | None = None, *,
               ground: str | None = None, overwrite: bool = False,
               frames: tuple[float, float] | None = None) -> InitResult:
    """Write ``output``: see the module docstring.

    params : sources of the values to author; the input's own authored
        attributes sit between their ``below`` and ``above``, as in a bake.

    Everything a bake checks before its first frame is checked first (output
    path, ground, parameters, colliders), so the stage written is one that
    bakes, except for its size: a grid too large for this machine's memory
    gives a warning with the estimate, since the stage may be baked elsewhere.
    Raises the same errors as :func:`usd_layered_ground.shot.read.read_input`.
    """
    check_output(output, input=input, overwrite=overwrite, probe_lock=False)
    got = read_input(input, params, ground=ground, frames=frames)
    g = got.grid
    need, have = memory_estimate(g, got.params.save_mib), int(available_memory() * MEMORY_FRACTION)
    if need > have:
        warnings.warn(f"a bake of this {g.nu} x {g.nv}-face, {g.layers}-layer ground would need "
                      f"about {need / 2**30:.1f} GiB, over this machine's limit of "
                      f"{have / 2**30:.1f} GiB; bake it on a larger machine, or raise "
                      f"layeredGround:cellSize or lower layeredGround:layerCount", stacklevel=2)
    merged = got.merged
    values = merged.values()
    for name in ("cell_size", "layer_spacing"):  # unit suffixes from a parameter file: to stage units
        if isinstance(values[name], str):
            values[name] = parse_length(values[name], got.scene.meters_per_unit, what=name)
    for spec in SPECS:  # a relative file path from a file or keyword is from the current folder:
        value = values.get(spec.name)  # authored from OUT's folder, where USD resolves it
        if spec.kind == "asset" and isinstance(value, str) and value and not os.path.isabs(value) \
                and not str(merged.origin.get(spec.name, "")).startswith("attribute "):
            values[spec.name] = Path(os.path.relpath(os.path.abspath(value),
                                                     os.path.abspath(Path(output).parent))).as_posix()
    colliders = [c.path for c in got.colliders]
    param_io.write_init_stage(output, got.scene, values, colliders)
    return InitResult(got.scene.ground.path, colliders, merged)
