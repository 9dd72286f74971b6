"""The one parameter model: defaults, presets, parameter files, the stage's
own attributes and flags.

Every parameter is declared once in :data:`SPECS` with its USD name, type,
default, units, valid range, doc string and display name. The USD schema
(``schemas/layeredGround/schema.usda``, written by ``python
schemas/generate.py`` in a checkout), ``usdlayer bake --help`` and the
table of docs/parameters.md (``python docs/params_table.py``) are rendered from it.

Sources are merged weakest first: the defaults, the preset, the ``--params``
TOML file, the ``layeredGround:*`` attributes authored on the input's ground
prim, and the command-line flags (see :class:`ParamSources`). The merged set
is validated in full before the first frame is baked.

Every parameter's flag, Python keyword and TOML key is its attribute's name in
snake_case (``layeredGround:cellSize``: ``cell_size``, ``--cell-size``); the old
short spellings (:data:`RENAMED`) still work, with a warning (docs/names.md).

Lengths (``cell_size``, ``layer_spacing``) are in stage units. Wherever a length is
given as text it may carry a unit suffix (``2cm``, ``0.5m``, ``10mm``); it is
converted with the stage's ``metersPerUnit`` when the scene is known. A
length of 0 means auto.

The package's modules, in data-flow order: :mod:`.specs` (the declarations
and :class:`Params`), :mod:`.lengths` (units), :mod:`.check` (validation) and
:mod:`.sources` (presets, files, merging and resolving). Import from here.
"""

from __future__ import annotations

from .check import validate, where
from .lengths import UNIT_METERS, parse_length
from .sources import (ParamSources, load_params_file, load_preset, merge, preset_names, read_params_file,
                      renamed, replace, resolve, warn_renamed)
from .specs import (
                      COLLIDER_RULES,
                      COLLIDER_SPECS,
                      DEFAULT_RESOLUTION,
                      RENAMED,
                      SPEC_BY_NAME,
                      SPEC_BY_USD,
                      SPECS,
                      Params,
                      Source,
                      Spec,
)

__all__ = ["COLLIDER_RULES", "COLLIDER_SPECS", "DEFAULT_RESOLUTION", "RENAMED", "SPECS", "SPEC_BY_NAME",
           "SPEC_BY_USD", "UNIT_METERS", "ParamSources", "Params", "Source", "Spec", "load_params_file",
           "load_preset", "merge", "parse_length", "preset_names", "read_params_file", "renamed",
           "replace", "resolve", "validate", "warn_renamed", "where"]
