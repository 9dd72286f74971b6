"""USD names of the schema and the tile attributes (the output layout's names: :mod:`.contract`)."""

GROUND_API = "LayeredGroundAPI"
COLLIDER_API = "LayeredGroundColliderAPI"
NAMESPACE = "layeredGround"
OPACITY = "primvars:displayOpacity"
NORMALS = "primvars:normals"
HOLES = "holeIndices"
POINTS = "points"
COUNTS = "faceVertexCounts"
INDICES = "faceVertexIndices"
EXTENT = "extent"
ST = "primvars:st"
COLOR = "primvars:displayColor"
#: Name of the schema plugin (plugInfo.json) that declares both API schemas.
PLUGIN_NAME = "layeredGround"
#: USD value type of each parameter kind (params.Spec.kind). Kind "path" is a
#: relationship, not an attribute. Lengths are double, so a cell size read
#: back reproduces the grid exactly; rule knobs are float, like UsdPhysics'.
USD_TYPES = {"int": "int", "float": "float", "length": "double", "bool": "bool", "str": "token",
             "floats": "float[]", "ints": "int[]", "rect": "double4", "asset": "asset"}
