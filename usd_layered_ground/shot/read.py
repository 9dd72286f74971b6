"""The input stage, read once: everything a bake needs before its first frame.

:func:`read_input` opens the stage, finds the ground (:mod:`.scene`), merges
and resolves the parameters with the ground prim's authored
``layeredGround:*`` values (:mod:`..usd.parameters`), lays out the grid, and finds
the colliders (:mod:`.colliders`). It allocates nothing the size of the grid,
so ``usdlayer init`` can read a ground far too large to bake on this machine.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..core.accumulate import on as accumulates
from ..core.grid import Grid
from ..errors import ParameterError
from ..params import Params, ParamSources, replace, resolve, where
from ..usd import parameters as param_io
from ..usd import tokens
from ..usd.contract import GROUND_PATH
from ..usd.stage_files import open_stage
from . import scene as scene_io
from .collider_rules import read_own_rules
from .colliders import ColliderGprim, find_colliders
from .softness import Softness, read_softness


@dataclass(frozen=True)
class BakeInput:
    """A read, checked input: the scene, its frames, parameters, grid and colliders."""

    scene: scene_io.Scene  #: the stage, its up axis and units, and the ground
    frames: list[float]  #: the integer timecodes to bake, in order
    #: the merged parameters with auto values still auto (what ``usdlayer init`` authors)
    merged: Params
    #: the parameters used, auto values resolved to stage units (what a bake records)
    params: Params
    grid: Grid
    colliders: list[ColliderGprim]
    #: every collider's own rule parameters, by path (:func:`.collider_rules.read_own_rules`),
    #: of all the bake's colliders (a region's too); empty when none has any
    collider_rules: dict = field(default_factory=dict)
    #: the painted softness (:mod:`.softness`), None when none is painted or every value is 1
    softness: Softness | None = None

    @property
    def ground(self) -> scene_io.GroundSpec:
        return self.scene.ground

    @property
    def art_directed(self) -> bool:
        """Whether the bake uses art direction (painted softness, a collider's rule override,
        ``accumulationRate``): it is then stamped contract v8 (docs/output.md)."""
        return bool(self.collider_rules) or accumulates(self.params.accumulation_rate) or self.softness is not None


def read_input(path: str, sources: ParamSources | None = None, *, ground: str | None = None,
               colliders: list[str] | None = None, frames: tuple[float, float] | None = None,
               stage_params: bool = True, purpose: str = "proxy-if-present",
               frames_outside: bool = False) -> BakeInput:
    """Read the input stage at ``path``.

    sources : parameter values around the stage's own (see ParamSources).
    stage_params : when False, the ground prim's ``layeredGround:*``
        attributes are not read: ``sources`` alone, over the defaults and
        the preset, give every value.
    ground, colliders, frames : as ``--ground``, ``--collider`` and ``--frames``.
    frames_outside : bake ``frames`` even when they lie wholly outside the
        stage's time range (``--frames-outside``).
    purpose : which of a model's render and proxy gprims collide, as
        ``--collider-purpose`` (:data:`.colliders.PURPOSE_RULES`).

    Raises InputError or SceneError for an input that cannot be baked, and
    ParameterError for a bad value, naming where it came from.
    """
    sources = sources if sources is not None else ParamSources()
    stage = open_stage(path)
    _warn_of_an_earlier_bake(stage, path)
    scene = scene_io.read_scene(stage, path, ground=ground)
    times = scene_io.timecodes(stage, frames, outside=frames_outside)
    # The ground prim must be known before its attributes can be read:
    # parameters merge here, after the scene.
    authored = param_io.read_ground_params(stage.GetPrimAtPath(scene.ground.path)) if stage_params else []
    merged = sources.merge(authored)
    scene_io.set_rest_surface(scene, merged.rest_surface, merged.rest_mesh,
                              origin=where(merged.origin.get("rest_mesh", "default"), "rest_mesh"),
                              params=merged)
    if merged.rectangle is not None:
        scene.ground.rect = scene_io.rect_to_ground(scene, merged.rectangle)
    else:
        _warn_of_a_partly_covered_rectangle(scene, stage.GetStartTimeCode())
    x0, y0, x1, y1 = scene.ground.rect
    params = resolve(merged, size=(x1 - x0, y1 - y0), meters_per_unit=scene.meters_per_unit,
                     rectangle=scene_io.rect_from_ground(scene, scene.ground.rect))
    cell_origin = where(params.origin.get("cell_size", "default"), "cell_size")
    grid = make_grid(scene.ground.rect, params, cell_origin)
    if merged.layer_spacing is None:  # auto: the cell used, not the one asked for
        used = grid.du if grid.nu * grid.du >= grid.nv * grid.dv else grid.dv
        if used != params.layer_spacing:
            params = replace(params, layer_spacing=used)
            grid = dataclasses.replace(grid, spacing=used)
    _warn_of_a_tiny_cell(grid, scene.meters_per_unit, cell_origin)
    _check_holes_over_an_earlier_bake(scene.stage, scene.path, params.holes)
    found = find_colliders(scene, colliders, times, layer_volume(scene.ground, grid), purpose=purpose)
    softness = read_softness(scene, params, grid)
    if softness is None and params.softness_field:  # an image of softness 1 throughout: unused
        params = replace(params, softness_field="", softness_channel=0)
    return BakeInput(scene, times, merged, params, grid, found, read_own_rules(found, params), softness)


def _check_holes_over_an_earlier_bake(stage, path: str, holes: str) -> None:
    """A bake of holes "both" writes its hole attributes in variants, and every
    local opinion is stronger than a variant's: it cannot override an earlier
    bake the shot composes whose hole attributes are local (any form but "both")."""
    prim = stage.GetPrimAtPath(GROUND_PATH)
    if holes != "both" or not prim:
        return
    attr = prim.GetAttribute(f"{tokens.NAMESPACE}:holes")
    earlier = str(attr.Get()) if attr and attr.HasAuthoredValue() else "opacity"
    if earlier != "both":
        raise ParameterError(f"holes = both cannot override the earlier bake that @{path}@ holds at "
                             f"<{GROUND_PATH}>: its holes are '{earlier}', written as local opinions, "
                             f"which are stronger than any variant; bake the clean shot, or bake "
                             f"with holes opacity or topology")


def _warn_of_an_earlier_bake(stage, path: str) -> None:
    """A stage that already holds a bake (one sublayering an earlier output):
    the new bake replaces it (:func:`..output.layout.override_earlier_bake`); say so
    once, naming the earlier bake's layer."""
    prim = stage.GetPrimAtPath(GROUND_PATH)
    if not prim:
        return
    layers = sorted({spec.layer.identifier for spec in prim.GetPrimStack()})
    where = ", ".join(f"@{x}@" for x in layers)
    warnings.warn(f"@{path}@ already holds a bake at <{GROUND_PATH}> (from {where}): it is ignored "
                  f"for detection, and this bake overrides it in full", stacklevel=3)


#: A ground mesh covering less of its axis-aligned rectangle than this is named
#: in a warning: the layered ground fills the whole rectangle.
COVERED = 0.98


def _warn_of_a_partly_covered_rectangle(scene, t: float) -> None:
    """A ground rotated about the up axis, or not a rectangle, covers only part of the
    axis-aligned rectangle of its bound, which the layered ground fills: say so, with
    the way out (``layeredGround:rectangle``)."""
    g = scene.ground
    tri = scene_io.world_triangles(scene, scene.stage.GetPrimAtPath(g.path), t)
    x0, y0, x1, y1 = g.rect
    if not len(tri) or (x1 - x0) * (y1 - y0) <= 0:
        return
    e1, e2 = tri[:, 1, :2] - tri[:, 0, :2], tri[:, 2, :2] - tri[:, 0, :2]
    area = 0.5 * float(np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum())
    share = area / ((x1 - x0) * (y1 - y0))
    if share < COVERED:
        w, d = x1 - x0, y1 - y0
        warnings.warn(f"the ground <{g.path}> covers {100 * share:.0f} % of the {w:g} x {d:g} rectangle "
                      f"it spans along the stage's axes (it is rotated about the up axis, or not a "
                      f"rectangle): the layered ground fills that whole rectangle, beyond the ground's "
                      f"edges; give layeredGround:rectangle (a --params file or the ground prim) the "
                      f"part to bake, or align the ground with the stage's axes", stacklevel=3)


#: Faces of less than this many metres on a grid of more than LARGE_GRID faces are
#: named: a length in metres given to a centimetre stage is read in centimetres.
TINY_CELL_M = 1e-3
LARGE_GRID = 4096 * 4096


def _warn_of_a_tiny_cell(grid: Grid, meters_per_unit: float, origin: str) -> None:
    """A huge grid of sub-millimetre faces is most often a length meant in metres on a
    stage in other units: say so before the bake allocates it."""
    cell_m = min(grid.du, grid.dv) * meters_per_unit
    if grid.nu * grid.nv > LARGE_GRID and cell_m < TINY_CELL_M:
        warnings.warn(f"{origin} = {min(grid.du, grid.dv):g} stage units is {cell_m * 1e3:.3g} mm on this "
                      f"stage (metersPerUnit {meters_per_unit:g}), a grid of {grid.nu} x {grid.nv} faces: "
                      f"a length without a unit is in stage units (give 2cm for 2 centimetres)",
                      stacklevel=3)


def make_grid(rect: tuple[float, float, float, float], params: Params, origin: str = "cell_size") -> Grid:
    """The grid over ``rect`` (ground frame): the rectangle stays, and the
    resolved cell size is adjusted so that a whole number of faces covers
    each side, with a warning when that moves it by more than 0.1 %.

    Raises ParameterError for a cell larger than the rectangle's longer side.
    """
    x0, y0, x1, y1 = rect
    w, d = x1 - x0, y1 - y0
    cell = params.cell_size
    if cell > max(w, d) * (1 + 1e-3):  # within the 0.1 % any cell is adjusted by silently
        raise ParameterError(f"{origin} = {cell:g} is larger than the ground's {w:g} x {d:g} "
                             f"rectangle; give a cell that fits it (at most {max(w, d):g})")
    nu, nv = max(1, round(w / cell)), max(1, round(d / cell))
    du, dv = w / nu, d / nv
    if max(abs(du - cell), abs(dv - cell)) > 1e-3 * cell:
        warnings.warn(f"{origin} = {cell:g} does not divide the {w:g} x {d:g} rectangle: its "
                      f"{nu} x {nv} faces are {du:.6g} x {dv:.6g}", stacklevel=3)
    return Grid(x0=x0, y0=y0, du=du, dv=dv, nu=nu, nv=nv, layers=params.layer_count,
                spacing=params.layer_spacing, tile=params.tile_size)


def layer_volume(ground: scene_io.GroundSpec, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi), ground frame: the box the layer stack fills, half a spacing
    beyond its top and bottom layers. A static gprim reaching into it collides."""
    g = grid
    lo = np.array([g.x0, g.y0, ground.bottom - (g.layers - 1) * g.spacing - 0.5 * g.spacing])
    hi = np.array([g.x0 + g.nu * g.du, g.y0 + g.nv * g.dv, ground.top + 0.5 * g.spacing])
    return lo, hi
