#!/usr/bin/python3
"""Headless regression of every experiment against results/baselines/ (docs/regression.md).

    scripts/regression.py [--full] [--only NAME ...]          # compare; exit 1 on drift or crash
    scripts/regression.py --update --reason "..." [--full]    # re-measure the baselines
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from yade_lab.regression import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
