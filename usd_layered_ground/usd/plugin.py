"""The layeredGround USD schema plugin: where it is installed, and registering it.

The plugin declares two codeless API schemas, ``LayeredGroundAPI`` (the
ground prim's parameters) and ``LayeredGroundColliderAPI`` (a collider's),
in ``generatedSchema.usda`` beside its ``plugInfo.json``. Importing
:mod:`usd_layered_ground.usd` (any of its modules) registers it, because USD
only takes schemas registered before its schema registry is first used, which
happens when the first stage is opened. Importing ``usd_layered_ground``, its
``core`` or its ``params`` does not: they work without usd-core.

A DCC (usdview, Houdini, Maya) finds it through ``PXR_PLUGINPATH_NAME``; see
docs/schema.md. The files are generated from the parameter model by ``python
schemas/generate.py``, a development tool of the source checkout.
"""

from __future__ import annotations

from pathlib import Path

from . import tokens

#: Name of the plugin in plugInfo.json.
PLUGIN_NAME = tokens.PLUGIN_NAME
#: The plugin's folder (generatedSchema.usda and plugInfo.json): package data,
#: the same path in a checkout (where ``schemas/layeredGround`` links to it) and
#: in an installed wheel.
SCHEMA_DIR = Path(__file__).resolve().parents[1] / "schemas" / "layeredGround"


def register() -> bool:
    """Register the schema plugin with USD, once. Idempotent.

    A plugin of the same name already registered (through
    ``PXR_PLUGINPATH_NAME``, or an earlier call) is kept. Returns whether the
    plugin is registered. This does not prove USD will use it: the schemas are
    read when the schema registry is first built, so a stage opened before
    registration leaves them unknown (``ApplyAPI`` then fails).
    """
    from pxr import Plug

    registry = Plug.Registry()
    if registry.GetPluginWithName(PLUGIN_NAME) is None and (SCHEMA_DIR / "plugInfo.json").is_file():
        registry.RegisterPlugins(str(SCHEMA_DIR))
    return registry.GetPluginWithName(PLUGIN_NAME) is not None
