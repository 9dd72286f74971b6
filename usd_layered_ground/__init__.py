"""Layered-ground deformation baked to time-sampled USD.

The method is Jacob Brooks' *Creating deformations and tunnels in a surface
using layered geometry with adaptive filtering* (2005): a stack of identical
grid layers whose faces turn transparent where a collider carves them, whose
rim normals face the collider, and whose top layer is displaced by rings of
heights smoothed with an adaptive box filter.

The Python API (:mod:`usd_layered_ground.api`, see docs/api.md)::

    import usd_layered_ground as lg
    report = lg.bake("shot.usda", "out.usdc", preset="snow", overwrite=True)

The package is grouped by stage, in data-flow order (docs/architecture.md):
``core`` (pure numpy) and ``params`` never import ``pxr``; ``usd``, ``shot``,
``output``, ``baking``, ``regions`` and ``tools`` build on them in that order.

Importing the package is light: the names below are imported on first use,
and nothing imports ``pxr`` until a module that touches USD is imported. The
first import of :mod:`usd_layered_ground.usd` (which every module opening a
stage imports) registers the ``layeredGround`` schema plugin with USD
(``LayeredGroundAPI``, ``LayeredGroundColliderAPI``), before any stage is
opened; see :mod:`usd_layered_ground.usd.plugin`. So ``core`` and ``params``
work without usd-core.

The package is typed (``py.typed``): a type checker sees every name of
``__all__`` through the ``TYPE_CHECKING`` imports below, the same names the
lazy ``__getattr__`` gives at run time.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .version import __version__

#: Why ``usd_layered_ground.Baker`` warns, and what to use instead (docs/api.md).
_BAKER_DEPRECATED = ("usd_layered_ground.Baker is deprecated and becomes internal in the next "
                    "release: call usd_layered_ground.bake(..., stop=threading.Event()) to stop a "
                    "bake from another thread, or usd_layered_ground.run(request) to bake a "
                    "BakeRequest")

if TYPE_CHECKING:  # what a type checker sees; at run time, __getattr__ imports them on first use
    from typing_extensions import deprecated

    from . import errors
    from .api import PathLike, bake, init, read_input, request, run
    from .baking.baker import BakeRequest, ProgressFn
    from .baking.baker import Baker as _Baker
    from .baking.init_stage import InitResult
    from .baking.report import BakeReport
    from .baking.spool import FrameReport
    from .core.grid import Grid
    from .params import Params, ParamSources
    from .shot.read import BakeInput
    from .usd.contract import CONTRACT_VERSION, Bake, open_bake

    @deprecated("usd_layered_ground.Baker becomes internal in the next release: call "
                "usd_layered_ground.bake(..., stop=threading.Event()) or usd_layered_ground.run")
    class Baker(_Baker):
        ...


#: Each public name and the module it is imported from on first use, so that
#: ``import usd_layered_ground`` stays light (a DCC or a Dask worker may only
#: want the parameters) and does not need usd-core. ``errors`` is a module.
_API = {
    # functions
    "bake": "api", "run": "api", "request": "api", "read_input": "api", "init": "api",
    "open_bake": "usd.contract",
    # the request and what comes back
    "BakeRequest": "baking.baker", "BakeReport": "baking.report", "FrameReport": "baking.spool",
    "BakeInput": "shot.read", "InitResult": "baking.init_stage", "Bake": "usd.contract",
    # the types they need
    "ParamSources": "params", "Params": "params", "Grid": "core.grid",
    "ProgressFn": "baking.baker", "PathLike": "api",
    "CONTRACT_VERSION": "usd.contract",
    "errors": None,
}

#: The public names: a literal list, as type checkers read it (tests/api/test_typed_api.py checks
#: that it is ``_API``'s names and the ``TYPE_CHECKING`` imports').
__all__ = [
    "__version__",
    "bake", "run", "request", "read_input", "init", "open_bake",
    "BakeRequest", "BakeReport", "FrameReport", "BakeInput", "InitResult", "Bake",
    "ParamSources", "Params", "Grid", "ProgressFn", "PathLike", "CONTRACT_VERSION",
    "errors",
]


def __getattr__(name: str):
    import importlib

    if name == "Baker":  # not kept in globals(): every access warns
        import warnings

        warnings.warn(_BAKER_DEPRECATED, DeprecationWarning, stacklevel=2)
        return importlib.import_module(f"{__name__}.baking.baker").Baker
    if name in _API:
        module = _API[name]
        if module is None:
            return importlib.import_module(f"{__name__}.{name}")
        value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
