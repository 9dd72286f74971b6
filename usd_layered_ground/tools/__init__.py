"""Reading a bake back: ``info``, ``diff``, ``validate``, ``preview`` and ``maps``.
They read only :mod:`..usd` and :mod:`..output` (and the pure core and parameters)."""
