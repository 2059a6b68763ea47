"""torchfuzzy: fractional-order Takagi–Sugeno fuzzy multi-models in PyTorch.

The public API is listed here; everything else lives in modules a user never has to open.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# Where each public name lives. Nothing is imported until it is first used, so that
# `torchfuzzy --help` answers without importing torch, and a model embedded in a controller never
# pays for matplotlib (the figures).
_EXPORTS: dict[str, tuple[str, ...]] = {
    "clustering": (
        "SKFCM",
        "SatisfactoryFCM",
        "fcm",
        "fcm_membership",
        "fuzzy_widths",
        "kmeans",
        "satisfactory_candidates",
    ),
    "consequent": ("IllConditionedWarning", "TSConsequent", "solve_consequents"),
    "constraints": ("Interval", "Positive"),
    "datasets": (
        "EXCITATIONS",
        "NONLINEARITIES",
        "Table",
        "academic_example",
        "fractional_hammerstein",
        "fractional_narx",
        "load_daisy",
        "load_io",
        "load_table",
        "time_split",
    ),
    "experiment": ("evaluate", "format_summary", "run_academic", "run_experiment"),
    "features": ("InputFeatures",),
    "fractional": ("GLDifference",),
    "functional": ("gl_difference", "gl_weights"),
    "identification": (
        "FOCUSES",
        "SOLVERS",
        "AlphaUncertainty",
        "FitHistory",
        "FractionalTSRegressor",
        "Settings",
        "alpha_uncertainty",
        "identify",
    ),
    "metrics": ("error_range", "fit_percent", "mse", "report", "rmse"),
    "model": ("FractionalTSModel", "NotFittedError", "RuleBase", "SimulationDivergedError"),
    "monitoring": (
        "Logger",
        "NullLogger",
        "TensorBoardLogger",
        "make_logger",
        "read_scalars",
        "read_tags",
    ),
    "plots": ("plot_alpha", "plot_fit", "plot_io", "plot_memberships", "save_figure"),
    "regressors": ("fractional_regressor", "lag_regressor", "max_lag", "regressor_names"),
    "scheduler": ("GaussianScheduler",),
}
_HOME = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(["__version__", *_HOME])


def __getattr__(name: str) -> Any:
    module = _HOME.get(name)
    if module is not None:
        value = getattr(importlib.import_module(f".{module}", __name__), name)
        globals()[name] = value  # later lookups skip this hook
        return value
    # `torchfuzzy.experiment.PAPER_SETTINGS` after a bare `import torchfuzzy` worked while this
    # file imported every module; it still does.
    try:
        return importlib.import_module(f".{name}", __name__)
    except ModuleNotFoundError as err:
        if err.name != f"{__name__}.{name}":
            raise
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})

