"""The collider purpose rules' names (``--collider-purpose``), apart from the rules
(:mod:`.groups`), so the command line names them without importing USD."""

#: ``proxy-if-present`` (the default): a model's proxy gprims collide, its render ones only
#: when it has none; ``render``: its render gprims collide, its proxy ones do not.
PURPOSE_RULES = ("proxy-if-present", "render")
