import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)
os.environ["OMP_NUM_THREADS"] = "1"  # one thread: results are bitwise reproducible


def pytest_configure(config):
    config.addinivalue_line("markers", "yade: runs YADE simulations (seconds to a minute each)")
