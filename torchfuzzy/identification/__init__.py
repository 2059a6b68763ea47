"""Identification of a fractional TS fuzzy model from data (SPEC §4, paper section 3.2, Table 1).

The pipeline reads as its stages, one file each:

- :mod:`.settings` — every setting, declared once (defaults, checks, help, CLI flags);
- :mod:`.rules` — SKFCM centres, widths and the rule count, then θ by least squares (eq 20);
- :mod:`.prediction` — α and widths on the one-step cost (LM with variable projection, or a
  torch optimiser alternating with LS);
- :mod:`.simulation` — α, widths and θ on the free-run error;
- :mod:`.separate` — an order for the output and one per input, where the held-out free run
  says so (``separate_orders=True``);
- :mod:`.refit` — the same on every training row, to convergence (``refit=True``);
- :mod:`.solvers` (``SOLVERS``), :mod:`.objective` (residuals, stop reasons), :mod:`.run`
  (records, logging, progress), :mod:`.checkpoint` (save and resume);
- :mod:`.pipeline` — :func:`identify`, which composes them (``STAGES``);
- :mod:`.alpha_start` — the α profile; :mod:`.uncertainty` — α's standard error;
  :mod:`.estimator` — the scikit-learn style wrapper.
"""

from __future__ import annotations

from .alpha_start import alpha_profile
from .estimator import FractionalTSRegressor
from .history import FitHistory
from .pipeline import STAGES, identify
from .settings import FOCUSES, Settings
from .solvers import SOLVERS
from .uncertainty import AlphaUncertainty, alpha_uncertainty

__all__ = [
    "FOCUSES",
    "SOLVERS",
    "STAGES",
    "AlphaUncertainty",
    "FitHistory",
    "FractionalTSRegressor",
    "Settings",
    "alpha_profile",
    "alpha_uncertainty",
    "identify",
]
