"""Third-party Python packages that Debian does not ship, installed by ``make setup`` into ``<repo>/.deps``.

They are pure-Python wheels pinned in ``.ci/requirements-deps.txt`` and installed with ``pip --no-deps
--target .deps`` by Debian's ``/usr/bin/python3``, so they can never bring a second numpy (YADE's bindings
need Debian's numpy 1.24): their own dependencies (numpy, scipy, matplotlib, pandas) are Debian's packages.
The directory is *appended* to ``sys.path``, behind Debian's packages.
"""
from __future__ import annotations

import os
import sys

DEPS_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".deps")


def salib():
    """SALib (Herman & Usher 2017; Iwanaga et al. 2022): ``(SALib.sample.morris, SALib.analyze.morris)``."""
    if os.path.isdir(DEPS_DIR) and DEPS_DIR not in sys.path:
        sys.path.append(DEPS_DIR)
    try:
        from SALib.analyze import morris as analyze
        from SALib.sample import morris as sample
    except ImportError as exc:
        raise RuntimeError(f"SALib is not installed ({exc}): run `make setup` (it installs the pinned wheels of "
                           f".ci/requirements-deps.txt into {DEPS_DIR})") from None
    import numpy
    if not numpy.__file__.startswith("/usr/lib/python3/"):  # pragma: no cover - a broken installation
        raise RuntimeError(f"numpy imported from {numpy.__file__}, not Debian's: YADE needs Debian's numpy")
    return sample, analyze
