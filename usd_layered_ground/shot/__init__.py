"""The shot read into a :class:`~usd_layered_ground.shot.read.BakeInput`: units, time range,
ground and rest surface, colliders (gprims, groups, skinning, instancing, visibility)."""
