"""Writing a bake: the layer stack's layout, rest tiles, the writer and its process, the partial
file and its checkpoints, refined tiles."""
