"""Opening USD files, with every failure said in one line.

:func:`open_layer` opens a file's root layer alone (no composition);
:func:`open_stage` opens it composed, :func:`open_own_stage` composed of its
own layer alone (what it sublayers muted). Each raises one exception, by default
:class:`~usd_layered_ground.errors.InputError`, whose message is
``"<prefix>: <reason>"``: the prefix names the file (``cannot open @f.usda@``
unless the caller gives its own), the reason is a few words (``no such
file``) or USD's own (:func:`~usd_layered_ground.errors.tf_reason`).
"""

from __future__ import annotations

import hashlib
import os

from pxr import Sdf, Tf, Usd

from ..errors import InputError, LayeredGroundError, tf_reason


def _prefix(path: str, prefix: str | None) -> str:
    return f"cannot open @{path}@" if prefix is None else prefix


def check_readable(path: str | os.PathLike, *, error: type[LayeredGroundError] = InputError,
                   prefix: str | None = None) -> str:
    """The path as text, once it names a readable file; ``error`` naming it otherwise."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise error(f"{_prefix(path, prefix)}: no such file")
    if os.path.isdir(path):
        raise error(f"{_prefix(path, prefix)}: it is a directory")
    if not os.access(path, os.R_OK):
        raise error(f"{_prefix(path, prefix)}: permission denied")
    return path


def open_layer(path: str | os.PathLike, *, error: type[LayeredGroundError] = InputError,
               prefix: str | None = None) -> Sdf.Layer:
    """A file's root layer alone, fresh from disk, without composing it.

    The layer is opened anonymously, so a layer of the same file already held
    (and maybe edited) elsewhere in the process is not reused.
    """
    return _open(path, Sdf.Layer.OpenAsAnonymous, "layer", error, prefix)


def reopen_layer(path: str | os.PathLike, *, error: type[LayeredGroundError] = InputError,
                 prefix: str | None = None) -> Sdf.Layer:
    """A file's layer to edit and save in place: the one this process holds,
    reloaded from disk (the file is the truth), or else opened."""
    def find_or_open(p: str) -> Sdf.Layer | None:
        layer = Sdf.Layer.Find(p)
        if layer is None:
            return Sdf.Layer.FindOrOpen(p)
        layer.Reload(True)
        return layer

    return _open(path, find_or_open, "layer", error, prefix)


def open_stage(path: str | os.PathLike, *, load=Usd.Stage.LoadAll,
               error: type[LayeredGroundError] = InputError, prefix: str | None = None) -> Usd.Stage:
    """A file opened as a composed stage (payloads loaded unless ``load`` says otherwise)."""
    return _open(path, lambda p: Usd.Stage.Open(p, load), "stage", error, prefix)


def open_own_stage(path: str | os.PathLike, *, error: type[LayeredGroundError] = InputError,
                   prefix: str | None = None) -> tuple[Usd.Stage, list[str]]:
    """A file opened as a stage of what its root layer itself authors, and the
    identifiers of the layers it sublayers that opened, muted on that stage
    (so never composed).

    A sublayer that does not open stays in the layer stack: composing it says
    it is missing. The stage is opened empty and filled after the muting, so a
    muted file's references and payloads are never opened.
    """
    def opener(p: str) -> Usd.Stage:
        return Usd.Stage.OpenMasked(p, Usd.StagePopulationMask(), Usd.Stage.LoadNone)

    stage = _open(path, opener, "stage", error, prefix)
    root = stage.GetRootLayer()
    subs = [Sdf.Layer.Find(Sdf.ComputeAssetPathRelativeToLayer(root, sub)) for sub in root.subLayerPaths]
    muted = [layer.identifier for layer in subs if layer is not None]
    stage.MuteAndUnmuteLayers(muted, [])
    stage.SetPopulationMask(Usd.StagePopulationMask.All())
    stage.Load()
    return stage, muted


def composed_files(stage) -> list[str]:
    """The real paths of the files ``stage`` composes: its root layer, sublayers, references,
    payloads and the value clips it opened; anonymous layers left out."""
    got = []
    for layer in stage.GetUsedLayers(includeClipLayers=True):
        if not layer.anonymous and layer.realPath and layer.realPath not in got:
            got.append(layer.realPath)
    return got


def _open(path, opener, what: str, error: type[LayeredGroundError], prefix: str | None):
    """``opener(path)`` once the file is readable, any failure as one ``error``."""
    path = check_readable(path, error=error, prefix=prefix)
    try:
        got = opener(path)
    except Tf.ErrorException as exc:
        raise error(f"{_prefix(path, prefix)}: {tf_reason(exc)}") from None
    if got is None:
        raise error(f"{_prefix(path, prefix)}: not a USD {what} (expected .usda, .usdc or .usd)")
    return got


def input_fingerprint(stage) -> str:
    """A digest of every file the input stage reads: its root layer and every
    layer it composes. A resumed bake refuses an input that changed."""
    digests = []
    for layer in stage.GetUsedLayers():
        path = layer.realPath
        if layer.anonymous or not path or not os.path.isfile(path):
            continue
        h = hashlib.blake2b(digest_size=16)
        with open(path, "rb") as f:
            while chunk := f.read(1 << 20):
                h.update(chunk)
        digests.append(h.hexdigest())
    return hashlib.blake2b("".join(sorted(digests)).encode(), digest_size=16).hexdigest()
