"""Running the project's tile checks as USD validators.

The checks (:mod:`usd_layered_ground.tools.tile_checks`) are registered once
per process with the ``UsdValidation`` framework under the keyword
``layeredGround``, and run in one :class:`UsdValidation.ValidationContext`
with USD's built-in validators. Built-in errors count as problems too;
built-in warnings are reported apart and do not fail.

A bake is judged by what its own layer authors: it is validated with the input
it sublayers muted, and the input, validated as a stage of its own, is
reported apart (:attr:`ValidationReport.inputs`): its faults are not the bake's.
"""

from __future__ import annotations

import os
import re
import threading
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdValidation

from ..errors import InputError
from ..output.partial import unfinished
from ..output.refined import seams_agree
from ..usd import contract, tokens
from ..usd.stage_files import open_own_stage, open_stage
from .cover_checks import cover_problems
from .seam_checks import seam_problems
from .tile_checks import CHECKS, Problem, Tile

#: Keyword every project validator carries.
KEYWORD = tokens.NAMESPACE


@dataclass
class ValidationReport:
    """What :func:`validate_stage` found.

    problems : one line per error (the project's checks and built-in errors)
        in what the bake's own layer authors.
    warnings : one line per built-in warning; these do not make a bake invalid.
    inputs : per file the bake sublayers (its input), in order: the file and
        the built-in errors found in it, validated as a stage of its own (with
        what it composes). These are the input's, not the bake's.
    """

    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    inputs: list[tuple[str, list[str]]] = field(default_factory=list)


def validator_names() -> list[str]:
    return [f"{KEYWORD}:{name}" for name, _, _ in CHECKS]


def is_tile(prim: Usd.Prim) -> bool:
    """A tile mesh of the layered ground: </LayeredGround/Layer_NNN/Tile_RRR_CCC>."""
    path = prim.GetPath()
    return (path.pathElementCount == 3 and path.HasPrefix(contract.GROUND_PATH)
            and contract.parse_layer_name(path.GetParentPath().name) is not None
            and contract.parse_tile_name(path.name) is not None and prim.IsA(UsdGeom.Mesh))


def _task(name: str, check: Callable[[Tile], Iterable[Problem]]):
    Err = UsdValidation.ValidationError
    kind = UsdValidation.ValidationErrorType.Error

    def task(prim: Usd.Prim, time_range: UsdValidation.ValidationTimeRange):
        if not is_tile(prim):
            return []
        stage = prim.GetStage()
        try:
            tile = Tile(prim, time_range)
            return [Err(name, kind, [UsdValidation.ValidationErrorSite(stage, prim.GetPath().AppendProperty(a))],
                        f"{tile.where(a, t)}: {msg}")
                    for a, t, msg in check(tile)]
        except Exception as exc:  # a bug here must fail validation, not vanish into a Tf error
            return [Err("InternalError", kind, [UsdValidation.ValidationErrorSite(stage, prim.GetPath())],
                        f"<{prim.GetPath()}>: validator {KEYWORD}:{name} failed: "
                        f"{type(exc).__name__}: {exc}")]

    return task


_lock = threading.Lock()


def register_validators() -> list[UsdValidation.Validator]:
    """Register the project's validators (once per process) and return them."""
    registry = UsdValidation.ValidationRegistry()
    with _lock:
        for name, doc, check in CHECKS:
            full = f"{KEYWORD}:{name}"
            if registry.HasValidator(full):
                continue
            metadata = UsdValidation.ValidatorMetadata(
                name=full, doc=doc, keywords=[KEYWORD], schemaTypes=["UsdGeomMesh"],
                isTimeDependent=name != "FirstFrameSamples")
            registry.RegisterPrimValidator(metadata, _task(name, check))
    return [registry.GetOrLoadValidatorByName(n) for n in validator_names()]


def _natural_key(line: str):
    # t=2 before t=14, Tile_000_002 before Tile_000_010.
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", line)]


def _stage_wide(error) -> bool:
    """An error of a validator that reads the layers, not the composed prims
    (an unresolvable dependency): it walks what a muted sublayer holds too."""
    return not any(site.IsPrim() or site.IsProperty() for site in error.GetSites())


def validate_stage(stage: Usd.Stage, *, builtin_only: bool = False,
                   theirs: Callable[[str], bool] | None = None) -> ValidationReport:
    """Run the project's validators with every built-in one on ``stage``, a bake
    (see :func:`validate_path`); with ``builtin_only`` the built-in ones alone.

    ``theirs(message)`` True leaves out an error that names no prim (a layer
    walk's, :func:`_stage_wide`): one the muted input reports itself.
    The stage must stay alive until this returns: error sites hold weak
    pointers to it.
    """
    register_validators()
    report = ValidationReport()
    own = set(validator_names())
    validators = [v for v in UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
                  if not (builtin_only and v.GetMetadata().name in own)]
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    for e in errors:
        if theirs is not None and _stage_wide(e) and theirs(e.GetMessage()):
            continue
        kind = e.GetType()
        validator = e.GetValidator()
        vname = validator.GetMetadata().name if validator else ""
        line = e.GetMessage() if vname in own else f"{e.GetMessage()} [{e.GetIdentifier()}]"
        if kind == UsdValidation.ValidationErrorType.Error:
            report.problems.append(line)
        elif kind == UsdValidation.ValidationErrorType.Warn:
            report.warnings.append(line)
    # A fault in the rest class is seen through every layer that inherits it: once is enough.
    report.problems = sorted(set(report.problems), key=_natural_key)
    report.warnings = sorted(set(report.warnings), key=_natural_key)
    return report


def hole_forms_agree(bake: contract.Bake):
    """Problems where a bake of holes "both" carves other faces in its two
    variants: at every sample time of either, the topology variant's faces are
    those of non-zero opacity in the opacity variant."""
    layer, g = bake.layer, bake.grid
    for k in range(g.layers):
        for r, c in bake.tiles():
            topo = Sdf.Path(contract.variant_tile_path("topology", k, r, c)).AppendProperty(tokens.INDICES)
            opac = Sdf.Path(contract.variant_tile_path("opacity", k, r, c)).AppendProperty(tokens.OPACITY)
            times = sorted(set(layer.ListTimeSamplesForPath(topo)) | set(layer.ListTimeSamplesForPath(opac)))
            j0, j1, i0, i1 = g.tile_faces(r, c)
            for t in times:
                kept = contract.faces_present(bake.value_at(bake.tile_attr(k, r, c, tokens.INDICES), t),
                                              j1 - j0, i1 - i0)
                opaque = bake.tile_array(k, r, c, tokens.OPACITY, t, (j1 - j0, i1 - i0), 1.0) > 0
                if not np.array_equal(kept, opaque):
                    f = int(np.flatnonzero((kept != opaque).ravel())[0])
                    yield (f"<{contract.tile_path(k, r, c)}> at t={t:g}: face {f} is "
                           f"{'kept' if kept.ravel()[f] else 'left out'} in variant holes=topology but "
                           f"{'opaque' if opaque.ravel()[f] else 'carved'} in variant holes=opacity")
                    break


def validate_input(identifier: str) -> ValidationReport:
    """The built-in validators on the file a bake sublayers, opened as a stage of
    its own: what it and what it composes get wrong, the bake aside."""
    try:
        stage = open_stage(identifier)
    except InputError as exc:  # opened as a sublayer, but not as a stage
        return ValidationReport(problems=[str(exc)])
    return validate_stage(stage, builtin_only=True)


def validate_path(path: str | os.PathLike) -> ValidationReport:
    """Open a bake and validate what its own layer authors, the input it
    sublayers muted; then the input on its own (:attr:`ValidationReport.inputs`).

    Raises InputError when the file cannot be opened or is no bake
    (:func:`usd_layered_ground.usd.contract.read_bake`).
    """
    path = os.fspath(path)
    with Tf.DiagnosticTrap() as trap:
        stage, muted = open_own_stage(path)
        bake = contract.read_bake(stage.GetRootLayer(), path)
        stopped = unfinished(bake)
        if stopped is not None:  # its frames after the last checkpoint are missing: that alone
            trap.ClearWarnings()
            trap.ClearStatuses()
            return ValidationReport(problems=[stopped[1]])
        inputs = [(ident, validate_input(ident)) for ident in muted]
        said = {line for _, r in inputs for line in r.problems + r.warnings}
        theirs = (lambda message: any(line.startswith(f"{message} [") for line in said))
        report = validate_stage(stage, theirs=theirs)
        report.inputs = [(ident, r.problems) for ident, r in inputs]
        report.warnings += [f"the input @{ident}@: {w}" for ident, r in inputs for w in r.warnings]
        if bake.holes == "both":
            # the other variant too, and the two forms carve the same faces
            ground = stage.GetPrimAtPath(contract.GROUND_PATH)
            with Usd.EditContext(stage, stage.GetSessionLayer()):
                for form in contract.HOLES_VARIANTS[1:]:
                    ground.GetVariantSet(contract.HOLES_VARIANT_SET).SetVariantSelection(form)
                    other = validate_stage(stage, theirs=theirs)
                    report.problems += [f"{p} (variant {contract.HOLES_VARIANT_SET}={form})"
                                        for p in other.problems]
                    report.warnings += [w for w in other.warnings if w not in report.warnings]
            report.problems += list(hole_forms_agree(bake))
        if bake.version is not None and bake.version >= 6:  # refined top-layer tiles (v6)
            report.problems += list(seams_agree(bake))
        report.problems += list(seam_problems(bake))  # every layer's seams whole (v9: lower layers' too)
        report.problems += list(cover_problems(bake))  # the rest cover (v7)
        # USD's own warnings (an unresolved sublayer, ...) repeat what the
        # composition and reference validators report as problems; drop them
        # rather than let them reach stderr as multi-line C++ diagnostics.
        trap.ClearWarnings()
        trap.ClearStatuses()
    return report
