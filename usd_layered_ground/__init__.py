"""Layered-ground deformation baked to time-sampled USD.

The method is Jacob Brooks' *Creating deformations and tunnels in a surface
using layered geometry with adaptive filtering* (2005): a stack of identical
grid layers whose faces turn transparent where a collider carves them, whose
rim normals face the collider, and whose top layer is displaced by rings of
heights smoothed with an adaptive box filter.

``usd_layered_ground.core`` is pure numpy; ``usd_layered_ground.usdio`` is the
only code that touches ``pxr``; ``usd_layered_ground.baker`` joins the two.

Importing the package registers the ``layeredGround`` USD schema plugin
(``LayeredGroundAPI``, ``LayeredGroundColliderAPI``) with USD, before any
stage is opened; see :mod:`usd_layered_ground.usdio.plugin`.
"""

__version__ = "0.1.0"

#: Version of the USD output contract written into every bake's customData.
CONTRACT_VERSION = 2

from .usdio import plugin as _plugin  # noqa: E402

# Before any stage is opened: USD reads schemas once, when its registry is built.
_plugin.register()
