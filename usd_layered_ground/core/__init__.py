"""Pure-numpy core: grid, collider shapes, collision, state and rules.

Nothing here imports ``pxr``. All arrays are in the canonical *ground frame*:
``x`` and ``y`` horizontal, ``h`` the height along the stage's up axis, in
stage units.
"""
