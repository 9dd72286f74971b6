"""The Python API: what pipelines call instead of the shell.

    import usd_layered_ground as lg

    report = lg.bake("shot.usda", "out.usdc", preset="snow", layer_count=24, overwrite=True)
    shot = lg.read_input("shot.usda", cell_size="2cm")  # ground, grid, colliders, frames
    lg.init("shot.usda", "shot_ground.usda", preset="sand")

Keyword parameters are the TOML keys of the parameter table (docs/parameters.md), each
the attribute's name in snake_case (an old spelling such as ``layers`` works, with a
:class:`~usd_layered_ground.errors.RenamedWarning`; docs/names.md), and rank
where the command line's flags rank: above a ``params_file`` and the ground
prim's authored ``layeredGround:*`` values. The bake's other keywords (``ground``,
``frames``, ``overwrite``, ...) are the fields of
:class:`~usd_layered_ground.baking.baker.BakeRequest` made with ``keyword``,
declared there once (:data:`~usd_layered_ground.baking.baker.KEYWORDS`):
:func:`bake` and :func:`request` take them by name, and their signatures, as
``help()`` and ``inspect.signature`` show them, are built from that declaration.

Errors are the exceptions of :mod:`usd_layered_ground.errors`, which the CLI
maps to its exit codes. No function here touches process state (signal
handlers, ``warnings`` hooks, logging configuration, USD diagnostic
delegates): it runs as well inside a Dask worker thread or a DCC's Python as
in ``usdlayer``. Warnings are issued with :func:`warnings.warn`, under the
caller's filters.
"""

from __future__ import annotations

import dataclasses
import inspect
import os
import threading
from typing import Any

from .baking.baker import KEYWORDS, Baker, BakeReport, BakeRequest, ProgressFn
from .baking.init_stage import InitResult, init_stage
from .errors import UsageError
from .params import ParamSources, Source, read_params_file, warn_renamed
from .shot.read import BakeInput
from .shot.read import read_input as _read_input

#: A file's path: text or a :class:`pathlib.Path` (any :class:`os.PathLike` of text).
PathLike = str | os.PathLike[str]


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
        raise UsageError(f"frames = {frames!r}: give (first, last), both included, "
                         f"or 'A:B'") from None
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


def run(request: BakeRequest, *, progress: ProgressFn | None = None,
        stop: threading.Event | None = None) -> BakeReport:
    """Bake a :class:`~usd_layered_ground.baking.baker.BakeRequest` (from :func:`request`,
    or built with its :class:`~usd_layered_ground.params.ParamSources`) and return the report.

    progress : called as ``progress(frames_done, frames_total, timecode)`` after each frame.
    stop : a :class:`threading.Event` (anything with ``is_set()``) that another thread may
        set: the bake stops after its current frame, saves a checkpoint and raises
        :class:`~usd_layered_ground.errors.Interrupted` (as on SIGTERM); the same call
        again (or with ``resume=True``) continues from that checkpoint.
    """
    return Baker(request).run(progress, stop)


def bake(input: PathLike, output: PathLike, *, progress: ProgressFn | None = None,
         stop: threading.Event | None = None, **keywords: Any) -> BakeReport:
    """Bake ``input`` into ``output`` (see docs/output.md) and return the report.

    progress, stop : as :func:`run`.
    preset, params_file : the preset, and a parameter file below the stage's own values.
    params : parameters by TOML key, their attribute's name in snake_case (``layer_count=24``,
        ``cell_size="2cm"``, ``ring_metric="euclidean"``); an old spelling warns (docs/names.md).

    A partial file that an interrupted run of the same bake left is continued unless
    ``restart``; one of another bake is refused (ResumeError) and kept. The other
    keywords, as the command line's flags of the same names (declared once, on
    :class:`~usd_layered_ground.baking.baker.BakeRequest`):
    """
    return run(request(input, output, **keywords), progress=progress, stop=stop)


def request(input: PathLike, output: PathLike, *, preset: str | None = None,
            params_file: PathLike | None = None, **keywords: Any) -> BakeRequest:
    """The :class:`~usd_layered_ground.baking.baker.BakeRequest` that :func:`bake` runs:
    its options from the keywords named in
    :data:`~usd_layered_ground.baking.baker.KEYWORDS`, every other keyword a parameter.
    The keywords, as the command line's flags of the same names:
    """
    options = {k: keywords.pop(k) for k in KEYWORDS if k in keywords}
    if "frames" in options:
        options["frames"] = frame_range(options["frames"])
    if options.get("edits") is not None:
        options["edits"] = os.fspath(options["edits"])
    return BakeRequest(os.fspath(input), os.fspath(output),
                       param_sources(preset=preset, params_file=params_file, **keywords),
                       **options)


def _declared_signatures() -> None:
    """Give :func:`request` and :func:`bake` the signatures and docs of their keywords, from
    their one declaration (:class:`BakeRequest`'s fields): what ``help()``, an IDE's
    completion of a live session and ``inspect.signature`` show."""
    P = inspect.Parameter
    fields = {f.name: f for f in dataclasses.fields(BakeRequest)}
    declared = [P(k, P.KEYWORD_ONLY, default=fields[k].default, annotation=fields[k].type)
                for k in KEYWORDS]
    lines = "".join(f"\n    {k} : {doc}" for k, doc in KEYWORDS.items())
    sources = [p for p in inspect.signature(request).parameters.values()
               if p.kind is P.KEYWORD_ONLY]  # preset, params_file: bake passes them on
    fn: Any
    for fn, extra in ((request, []), (bake, sources)):
        own = inspect.signature(fn)
        params = [p for p in own.parameters.values() if p.kind is not P.VAR_KEYWORD]
        fn.__signature__ = own.replace(parameters=[*params[:2], *declared, *params[2:], *extra,
                                                   P("params", P.VAR_KEYWORD, annotation="Any")])
        fn.__doc__ = (fn.__doc__ or "").rstrip() + lines + "\n"


_declared_signatures()


def init(input: PathLike, output: PathLike, *, ground: str | None = None, preset: str | None = None,
         params_file: PathLike | None = None, overwrite: bool = False, **params: Any) -> InitResult:
    """Write ``output``: a stage that sublayers ``input`` with every parameter
    authored on its ground prim (LayeredGroundAPI) and LayeredGroundColliderAPI
    on the colliders a bake would detect (``usdlayer init``)."""
    return init_stage(os.fspath(input), os.fspath(output),
                      param_sources(preset=preset, params_file=params_file, **params),
                      ground=ground, overwrite=overwrite)
