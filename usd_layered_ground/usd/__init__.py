"""USD itself: the output contract, tokens, the schema plugin, opening files, interpolation and
the layeredGround parameter attributes. Every folder above may use it.

Importing this package (any module of it) registers the ``layeredGround``
schema plugin with USD (:func:`.plugin.register`). Every module that opens a
stage or a layer imports one of its modules first, so the schemas are known
before USD builds its schema registry; ``core`` and ``params``, which never
import ``pxr``, never import this package either.
"""

from . import plugin as _plugin

# Before any stage is opened: USD reads schemas once, when its registry is built.
_plugin.register()
