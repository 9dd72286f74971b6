"""The bake: the baker's frame loop, the region plan, the report, checkpoints and resume, OUT's
lock and checks, memory, re-baking with an artist's edits, and ``usdlayer init``'s stage."""
