"""The version of usd_layered_ground, alone, so that any module can import it."""

__version__ = "0.1.0"
