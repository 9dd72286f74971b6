"""The layeredGround USD schema plugin and its generator, ``python schemas/generate.py``."""
