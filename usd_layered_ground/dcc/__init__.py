"""Scripts for DCCs, shipped with the package but run inside the DCC's own Python.

``blender.py`` is a Blender add-on and headless script (``python -m
usd_layered_ground.dcc.blender --path`` prints where it is). Nothing else in the
package imports these modules, and they import nothing of the package: a DCC
loads the file on its own.
"""
