"""Automatic calibration and sensitivity analysis of material cards against measured data.

* ``case``: case files (``load_case``), validated before any simulation;
* ``model``: ``LabModel(case, store)``, the lab as ``simulate(params) -> [Curve per condition]``;
* ``objective``: features, normalisation, weights, the objective J (pure functions on Curves);
* ``optimize``: trust-region response-surface optimiser for noisy expensive functions, and the
  parameter covariance;
* ``calibrate``: ``calibrate(case, out)``, the whole workflow and its outputs;
* ``sensitivity``: one-at-a-time sweeps and Morris screening.

See docs/calibration.md.
"""
from .case import Case, FreeParameter, load_case, validate_case  # noqa: F401
