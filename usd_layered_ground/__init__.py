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

Importing the package registers the ``layeredGround`` USD schema plugin
(``LayeredGroundAPI``, ``LayeredGroundColliderAPI``) with USD, before any
stage is opened; see :mod:`usd_layered_ground.usd.plugin`.
"""

from .version import __version__  # noqa: E402,F401

from .usd import plugin as _plugin  # noqa: E402

# Before any stage is opened: USD reads schemas once, when its registry is built.
_plugin.register()

#: The API's names, imported on first use so that ``import usd_layered_ground``
#: stays light (a DCC or a Dask worker may only want the parameters).
_API = {"bake": "api", "read_input": "api", "init": "api", "BakeReport": "baking.baker",
        "BakeRequest": "baking.baker", "Baker": "baking.baker", "BakeInput": "shot.read", "open_bake": "usd.contract", "Bake": "usd.contract",
        "CONTRACT_VERSION": "usd.contract", "errors": None}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        import importlib

        module = _API[name]
        if module is None:
            return importlib.import_module(f"{__name__}.{name}")
        value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
