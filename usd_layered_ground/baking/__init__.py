"""The bake: the baker's frame loop, the region plan, the report, checkpoints and resume, OUT's
lock, memory, and re-baking with an artist's edits."""
