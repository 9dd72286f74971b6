"""The partial file: what a bake writes before it moves it onto OUT, and its checkpoints.

A bake writes ``out.partial.usdc`` beside ``out.usdc`` and holds ``out.usdc.lock``.
Every checkpoint saves the partial file with a *resume record*: an ``over``
prim ``</LayeredGroundResume>`` (never part of OUT: the writer removes it
before the final save) whose ``customData`` holds the last complete frame,
the input's fingerprint, the settings and the running totals as JSON, and
whose attributes hold what the contract's float32 samples cannot give back
exactly: each top-layer tile's float64 displacement and its rim-locked
vertices, written only for the tiles that changed since the last
checkpoint. Everything else is read back from the samples themselves
(:func:`read_tiles`). A crate save appends in place, its old tail journaled
beside the file until the save is durable: a save that fails (disk full) or is
cut short (the process killed) is rolled back to its last checkpoint
(:mod:`.journal`).
"""

from __future__ import annotations

import json
import os
import signal
import warnings
from pathlib import Path

import numpy as np
from pxr import Sdf, Vt

from ..core.grid import Grid
from ..errors import ResumeError
from ..usd import contract as C
from ..usd.stage_files import open_layer, reopen_layer

#: Version of the resume record; a partial with another version is not resumed.
RESUME_FORMAT = 2


def partial_path(out: str | os.PathLike) -> Path:
    """The file a bake writes before moving it to OUT (same folder, same format)."""
    out = Path(out)
    return out.with_name(f"{out.stem}.partial{out.suffix}")


def lock_path(out: str | os.PathLike) -> Path:
    """The lock file of a bake to OUT: OUT's name + ``.lock``, beside it."""
    out = Path(out)
    return out.with_name(out.name + ".lock")


def read_record(path: str | os.PathLike) -> dict | None:
    """The resume record saved in a partial file, or None when it holds none
    (no checkpoint was saved yet, or it is a finished bake).

    The file is read fresh from disk, whatever this process holds in memory.
    Raises ResumeError when it cannot be read as USD at all.
    """
    path = os.fspath(path)
    layer = open_layer(path, error=ResumeError, prefix=f"the partial bake @{path}@ is damaged")
    record = record_of(layer, path)
    if record is not None:
        record["sublayers"] = list(layer.subLayerPaths)
    return record


def record_of(layer: Sdf.Layer, path: str = "") -> dict | None:
    """The resume record in an open partial file's ``layer``, or None (see :func:`read_record`)."""
    spec = layer.GetPrimAtPath(C.RESUME_PATH)
    if not spec:
        return None
    text = dict(spec.customData).get(C.CUSTOM_DATA_KEY, {}).get(C.RESUME_RECORD)
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        raise ResumeError(f"the partial bake @{path or layer.identifier}@ has a damaged resume record") from None


def unfinished(bake: C.Bake) -> tuple[float | None, str] | None:
    """A bake that holds a resume record is a partial file a stopped bake left: (the last frame
    it holds, or None when its record is damaged; one line saying so and how to finish it).
    None for a finished bake."""
    if not bake.layer.GetPrimAtPath(C.RESUME_PATH):
        return None
    first, end = bake.frame_range
    try:
        last = float((record_of(bake.layer, bake.path) or {})["last_frame"])
        held = f"it holds frames {first:g}:{last:g} of {first:g}:{end:g}"
    except (ResumeError, KeyError, TypeError, ValueError):
        last, held = None, "its resume record is damaged"
    p = Path(bake.path)
    out = p.with_name(p.stem[:-len(".partial")] + p.suffix) if p.stem.endswith(".partial") else None
    into = f" into @{out}@" if out is not None else ""
    return last, (f"@{bake.path}@ is an unfinished partial bake (resume record <{C.RESUME_PATH}>): {held}; "
                  f"run the same usdlayer bake command again to finish it{into}")


def held_range(bake: C.Bake) -> tuple[tuple[float, float], str | None]:
    """The frames ``bake`` holds, for the commands that read a partial file too (``preview``,
    ``maps``): ((first, last), None) for a finished bake, its baked range; for an unfinished
    partial bake, its first frame to its last checkpoint (the whole range when its record is
    damaged) and the words that name them (``"the frames 1:49 that the unfinished partial
    bake @x.partial.usdc@ holds (of 1:96)"``), for an error about a frame past them."""
    got = unfinished(bake)
    first, end = bake.frame_range
    if got is None or got[0] is None:
        return (first, end), None
    return (first, got[0]), (f"the frames {first:g}:{got[0]:g} that the unfinished partial bake "
                             f"@{bake.path}@ holds (of {first:g}:{end:g})")


def warn_if_unfinished(bake: C.Bake, then: str = "") -> None:
    """Warn that ``bake`` is an unfinished partial bake (see :func:`unfinished`), for the
    commands that read it anyway (``preview``, ``maps``): its frames end at its last
    checkpoint. ``then`` ends the line: what the command does about it."""
    got = unfinished(bake)
    if got is not None:
        warnings.warn(got[1] + then, stacklevel=3)


class SignalsHeld:
    """Defers SIGINT and SIGTERM while a file is being saved, so a stop request
    never lands between a save and its bookkeeping (main thread only)."""

    _SIGNALS = {signal.SIGINT, signal.SIGTERM}

    def __enter__(self):
        try:
            self._old = signal.pthread_sigmask(signal.SIG_BLOCK, self._SIGNALS)
        except (ValueError, OSError, AttributeError):
            self._old = None
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, self._old)
        return False


def write_record(layer: Sdf.Layer, record: dict, *, displacement: dict[tuple[int, int], np.ndarray],
                 locked: dict[tuple[int, int], np.ndarray], more: dict[str, np.ndarray] | None = None) -> None:
    """Author the resume record into the partial file's layer (saved by the caller).

    record : JSON-able — the last complete frame, fingerprints, running totals
    displacement : {(row, col): (fh + 1, fw + 1) float64} — top-layer tiles
        whose displacement changed since the last checkpoint, stage units
    locked : {(row, col): (fh + 1, fw + 1) bool} — top-layer tiles whose
        rim-locked vertices changed since the last checkpoint
    more : {attribute name: float64 or float32 array} — more of the state, raveled
        (the fine top layer: :func:`.refined.fine_record`)
    """
    with Sdf.ChangeBlock():
        spec = layer.GetPrimAtPath(C.RESUME_PATH) or Sdf.PrimSpec(layer, C.RESUME_NAME, Sdf.SpecifierOver)
        for (r, c), d in displacement.items():
            _resume_attr(spec, C.resume_attr_name("displacement", r, c), Sdf.ValueTypeNames.DoubleArray,
                         Vt.DoubleArray.FromNumpy(np.ascontiguousarray(d, np.float64).ravel()))
        for (r, c), m in locked.items():
            _resume_attr(spec, C.resume_attr_name("locked", r, c), Sdf.ValueTypeNames.IntArray,
                         Vt.IntArray.FromNumpy(np.flatnonzero(m).astype(np.int32)))
        for name, a in (more or {}).items():
            typ, cls = ((Sdf.ValueTypeNames.DoubleArray, Vt.DoubleArray) if a.dtype == np.float64
                        else (Sdf.ValueTypeNames.FloatArray, Vt.FloatArray))
            _resume_attr(spec, name, typ, cls.FromNumpy(np.ascontiguousarray(a).ravel()))
        spec.SetInfo("customData", {C.CUSTOM_DATA_KEY: {C.RESUME_RECORD: json.dumps(
            {**record, "format": RESUME_FORMAT}, sort_keys=True)}})


def drop_record(layer: Sdf.Layer) -> None:
    """Remove the resume record: a finished bake holds none."""
    if layer.GetPrimAtPath(C.RESUME_PATH):
        del layer.pseudoRoot.nameChildren[C.RESUME_NAME]


def _resume_attr(spec: Sdf.PrimSpec, name: str, typ, value) -> None:
    attr = spec.attributes.get(name)
    if attr is None:
        attr = Sdf.AttributeSpec(spec, name, typ, Sdf.VariabilityVarying, True)
    attr.default = value


def reopen(path: str | os.PathLike) -> Sdf.Layer:
    """Open the partial file again, to continue it (``--resume``)."""
    path = os.fspath(path)
    return reopen_layer(path, error=ResumeError, prefix=f"the partial bake @{path}@ is damaged")


def resume_arrays(layer: Sdf.Layer, g: Grid) -> tuple[dict[tuple[int, int], np.ndarray], dict[tuple[int, int], np.ndarray]]:
    """The exact top-layer state saved with the resume record.

    Returns ``(displacement, locked)``: {(row, col): (fh + 1, fw + 1)
    float64 displacement, stage units} and {(row, col): (fh + 1, fw + 1)
    bool}, for the tiles that ever had one.
    """
    spec = layer.GetPrimAtPath(C.RESUME_PATH)
    disp: dict[tuple[int, int], np.ndarray] = {}
    locked: dict[tuple[int, int], np.ndarray] = {}
    if not spec:
        return disp, locked
    for attr in spec.attributes:
        parsed = C.parse_resume_attr_name(attr.name)
        if parsed is None or not (0 <= parsed[1] < g.tiles_v and 0 <= parsed[2] < g.tiles_u):
            continue
        kind, r, c = parsed
        j0, j1, i0, i1 = g.tile_faces(r, c)
        shape = (j1 - j0 + 1, i1 - i0 + 1)
        value = np.asarray(attr.default)
        if kind == "displacement" and value.size == shape[0] * shape[1]:
            disp[(r, c)] = value.astype(np.float64).reshape(shape)
        elif kind == "locked":
            m = np.zeros(shape[0] * shape[1], dtype=bool)
            m[value[(value >= 0) & (value < m.size)]] = True
            locked[(r, c)] = m.reshape(shape)
    return disp, locked

