"""The Python API: what pipelines call instead of the shell.

    import usd_layered_ground as lg

    report = lg.bake("shot.usda", "out.usdc", preset="snow", layer_count=24, overwrite=True)
    shot = lg.read_input("shot.usda", cell_size="2cm")  # ground, grid, colliders, frames
    lg.init("shot.usda", "shot_ground.usda", preset="sand")

Keyword parameters are the TOML keys of the parameter table (docs/names.md: each
the attribute's name in snake_case; an old spelling such as ``layers`` works, with a
:class:`~usd_layered_ground.errors.RenamedWarning`) and rank
where the command line's flags rank: above a ``params_file`` and the ground
prim's authored ``layeredGround:*`` values. Errors are the exceptions of
:mod:`usd_layered_ground.errors`, which the CLI maps to its exit codes. No
function here touches process state (signal handlers, ``warnings`` hooks,
logging configuration, USD diagnostic delegates): it runs as well inside a
Dask worker thread or a DCC's Python as in ``usdlayer``. Warnings are issued
with :func:`warnings.warn`, under the caller's filters.
"""

from __future__ import annotations

import os
from typing import Any

from .baking.baker import Baker, BakeReport, BakeRequest, ProgressFn
from .baking.init_stage import InitResult, init_stage
from .errors import UsageError
from .params import ParamSources, Source, read_params_file, warn_renamed
from .shot.read import BakeInput
from .shot.read import read_input as _read_input

PathLike = str | os.PathLike


def param_sources(*, preset: str | None = None, params_file: PathLike | None = None,
                  **params: Any) -> ParamSources:
    """The parameter sources of a call: ``params_file`` below the stage's own
    values, ``preset`` and every keyword above them (as flags rank)."""
    below: list[Source] = []
    if params_file is not None:
        below.append(params_file_source(params_file))
    warn_renamed(params, "keyword")
    above: list[Source] = [("keyword preset", {"preset": preset})] if preset is not None else []
    above += [(f"keyword {k}", {k: v}) for k, v in params.items()]
    return ParamSources(below, above)


def params_file_source(path: PathLike) -> Source:
    """The source a parameter file gives: its values, with a
    :class:`~usd_layered_ground.errors.RenamedWarning` for each deprecated key in it."""
    origin = f"parameter file @{os.fspath(path)}@"
    values, old = read_params_file(path)
    warn_renamed(old, origin)
    return origin, values


def frame_range(frames) -> tuple[float, float] | None:
    """``frames`` as ``(first, last)``: a pair of numbers, or text ``"A:B"``."""
    if frames is None:
        return None
    if isinstance(frames, str):
        parts = frames.split(":")
    else:
        try:
            parts = list(frames)
        except TypeError:
            parts = []
    try:
        a, b = (float(x) for x in parts)
    except (TypeError, ValueError):
        raise UsageError(f"frames = {frames!r}: give (first, last), both included, or 'A:B'") from None
    return a, b


def read_input(input: PathLike, *, ground: str | None = None, colliders: list[str] | None = None,
               frames: tuple[float, float] | None = None, preset: str | None = None,
               params_file: PathLike | None = None, collider_purpose: str = "proxy-if-present",
               frames_outside: bool = False, **params: Any) -> BakeInput:
    """Read and check an input stage as a bake would, without baking or allocating the grid.

    Returns a :class:`~usd_layered_ground.shot.read.BakeInput`: the scene
    (stage, up axis, units, ground), the frames, the merged and the resolved
    parameters, the grid and the colliders.
    """
    sources = param_sources(preset=preset, params_file=params_file, **params)
    return _read_input(os.fspath(input), sources, ground=ground, colliders=colliders,
                       frames=frame_range(frames), purpose=collider_purpose,
                       frames_outside=frames_outside)


def bake(input: PathLike, output: PathLike, *, ground: str | None = None,
         colliders: list[str] | None = None, frames: tuple[float, float] | None = None,
         preset: str | None = None, params_file: PathLike | None = None, overwrite: bool = False,
         resume: bool = False, restart: bool = False, skip_bad_frames: bool = False,
         progress: ProgressFn | None = None, collider_purpose: str = "proxy-if-present",
         frames_outside: bool = False, edits: PathLike | None = None, writer: str = "inline",
         **params: Any) -> BakeReport:
    """Bake ``input`` into ``output`` (see README, The output) and return the report.

    ground, colliders, frames : as ``--ground``, ``--collider`` (a list) and ``--frames A:B``.
    collider_purpose : as ``--collider-purpose``: "proxy-if-present" (a model's proxy
        gprims collide when it has any, else its render ones) or "render".
    overwrite, resume, restart, skip_bad_frames : as the flags of the same names: a
        partial file that an interrupted run of the same bake left is continued unless
        ``restart``; one of another bake is refused (ResumeError) and kept.
    progress : called as ``progress(frames_done, frames_total, timecode)`` after each frame.
    edits : as ``--edits``: re-bake the existing ``output`` with this edits layer over it
        (README, Editing a frame); the report's ``edits`` lists them.
    writer : as ``--writer``: "inline" (this process authors and saves) or "process" (a writer
        process beside it, where one can be spawned; the same output).
    params : parameters by TOML key (``layer_count=24``, ``cell_size="2cm"``,
        ``ring_metric="euclidean"``).

    To stop a bake from another thread, build a :class:`~usd_layered_ground.baking.baker.Baker`
    from a :class:`~usd_layered_ground.baking.baker.BakeRequest` and call its
    ``request_stop()``: the bake saves a checkpoint and raises
    :class:`~usd_layered_ground.errors.Interrupted`.
    """
    return Baker(request(input, output, ground=ground, colliders=colliders, frames=frames,
                         preset=preset, params_file=params_file, overwrite=overwrite, resume=resume,
                         restart=restart, skip_bad_frames=skip_bad_frames,
                         collider_purpose=collider_purpose, frames_outside=frames_outside,
                         edits=edits, writer=writer, **params)).run(progress)


def request(input: PathLike, output: PathLike, *, ground: str | None = None,
            colliders: list[str] | None = None, frames: tuple[float, float] | None = None,
            preset: str | None = None, params_file: PathLike | None = None, overwrite: bool = False,
            resume: bool = False, restart: bool = False, skip_bad_frames: bool = False,
            collider_purpose: str = "proxy-if-present", frames_outside: bool = False,
            edits: PathLike | None = None, writer: str = "inline", **params: Any) -> BakeRequest:
    """The :class:`~usd_layered_ground.baking.baker.BakeRequest` that :func:`bake` runs."""
    return BakeRequest(os.fspath(input), os.fspath(output),
                       param_sources(preset=preset, params_file=params_file, **params),
                       ground=ground, colliders=colliders, frames=frame_range(frames),
                       frames_outside=frames_outside, overwrite=overwrite,
                       resume=resume, restart=restart, skip_bad_frames=skip_bad_frames,
                       collider_purpose=collider_purpose,
                       edits=None if edits is None else os.fspath(edits), writer=writer)


def init(input: PathLike, output: PathLike, *, ground: str | None = None, preset: str | None = None,
         params_file: PathLike | None = None, overwrite: bool = False, **params: Any) -> InitResult:
    """Write ``output``: a stage that sublayers ``input`` with every parameter
    authored on its ground prim (LayeredGroundAPI) and LayeredGroundColliderAPI
    on the colliders a bake would detect (``usdlayer init``)."""
    return init_stage(os.fspath(input), os.fspath(output),
                      param_sources(preset=preset, params_file=params_file, **params),
                      ground=ground, overwrite=overwrite)
