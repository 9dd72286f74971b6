"""USD itself: the output contract, tokens, the schema plugin, opening files, interpolation and
the layeredGround parameter attributes. Every folder above may use it."""
