"""Pure-numpy core: grid, collider shapes, collision, state and rules.

Nothing here imports ``pxr``. All arrays are in the canonical *ground frame*:
``x`` and ``y`` horizontal, ``h`` the height along the stage's up axis, in
stage units.

- :mod:`.grid`: the grid of faces and vertices, tiles, rest normals;
- :mod:`.shapes`, :mod:`.mesh`: collider shapes and the mesh queries;
- :mod:`.collision`: posed colliders, the faces they cover, sub-steps;
- :mod:`.state`: the mutable ground state and its dirty tiles;
- :mod:`.rule_params`: the rule parameters in stage units (the one conversion);
- :mod:`.motion`: velocity cases and gates; :mod:`.rings`: rings and the filter;
- :mod:`.rim`: rim normals; :mod:`.displacement`: the top layer's rise;
- :mod:`.rules`: one frame of every rule, combined, with conserve mode.
"""
