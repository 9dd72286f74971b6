"""Reading a bake back: ``info``, ``diff``, ``validate``, ``preview``, ``maps`` and ``init``.
They read only :mod:`..usd` and :mod:`..output`."""
