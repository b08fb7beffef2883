"""The compiled kernel (``_kernel.c``), imported in one place: the module,
or None when it is not built (the numpy references then serve)."""
from __future__ import annotations

import importlib

try:
    # (by name: an optional extension module, not a source of this package)
    kernel = importlib.import_module("mml_sim.model._kernel")
except ImportError:       # pragma: no cover - the numpy references serve
    kernel = None
