"""The engine boundary: the only package of the lab that imports YADE.

YADE 2023.02a's Python bindings live outside the default ``sys.path`` on Debian
(``/usr/lib/python3/dist-packages/yade`` is a dangling link). ``load_yade()`` puts the real
package directory on the path, caps OpenMP threads *before* the import (imported YADE would
otherwise use every core) and returns the ``yade`` module. Imported as a library, YADE opens
no listening socket (the ``yade`` executable would open a Python prompt on port 9000 and an
XMLRPC server on 21000).
"""
from __future__ import annotations

import os
import sys

YADE_PY_DIR = os.environ.get("YADE_LAB_YADE_PY", "/usr/lib/x86_64-linux-gnu/yade-double/py")

_yade = None


def load_yade(threads: int | None = None):
    """Import YADE as a library with ``threads`` OpenMP threads (default: $OMP_NUM_THREADS or 1)."""
    global _yade
    if _yade is not None:
        return _yade
    if threads is not None:
        os.environ["OMP_NUM_THREADS"] = str(int(threads))
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if not os.path.isdir(os.path.join(YADE_PY_DIR, "yade")):
        from ..errors import LabError
        raise LabError(f"YADE's Python package is not in {YADE_PY_DIR}: run 'make setup' (Debian package yade)")
    if YADE_PY_DIR not in sys.path:
        sys.path.insert(0, YADE_PY_DIR)
    import yade  # noqa: E402  (prints 'Using python version' once)
    import yade.utils  # noqa: F401
    import yade.pack  # noqa: F401
    _yade = yade
    return yade


def yade_version() -> str:
    y = load_yade()
    import yade.config
    return str(yade.config.version)
