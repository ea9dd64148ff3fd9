"""``qpsolvers`` without the seconds it spends importing jax for a backend that cannot load.

qpsolvers probes each optional backend at import. Its jaxopt OSQP backend imports ``jax.numpy``
before ``jaxopt``: with jax installed (``octscan[data]`` brings it, through Minari) and jaxopt
absent, every process that imported qpsolvers paid ~2 s and ~160 MB for an import that then
failed. :func:`import_qpsolvers` hides jax during qpsolvers' import in exactly that case (jaxopt
not installed, jax not imported yet), so the available solvers are the same.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from types import ModuleType


def import_qpsolvers() -> ModuleType:
    """The ``qpsolvers`` module (imported once per process; see the module docstring)."""
    if "qpsolvers" in sys.modules or "jax" in sys.modules:
        return importlib.import_module("qpsolvers")
    if importlib.util.find_spec("jaxopt") is not None:  # its backend can load: import jax
        return importlib.import_module("qpsolvers")
    sys.modules["jax"] = None  # type: ignore[assignment]  # `import jax` raises ImportError
    try:
        return importlib.import_module("qpsolvers")
    finally:
        if sys.modules.get("jax", 0) is None:
            del sys.modules["jax"]  # a later `import jax` (Minari) works as usual
