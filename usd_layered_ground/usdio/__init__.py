"""USD input and output: the only code in the package that imports ``pxr``."""
