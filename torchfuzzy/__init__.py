"""torchfuzzy: fractional-order Takagi–Sugeno fuzzy multi-models in PyTorch.

The public API is listed here; everything else lives in modules a user never has to open.
"""

from .clustering import (
    SKFCM,
    SatisfactoryFCM,
    fcm,
    fcm_membership,
    fuzzy_widths,
    kmeans,
    satisfactory_candidates,
)
from .consequent import IllConditionedWarning, TSConsequent, solve_consequents
from .constraints import Interval, Positive
from .datasets import (
    EXCITATIONS,
    NONLINEARITIES,
    Table,
    academic_example,
    fractional_hammerstein,
    fractional_narx,
    load_daisy,
    load_io,
    load_table,
    time_split,
)
from .experiment import evaluate, format_summary, run_academic, run_experiment
from .fractional import GLDifference
from .functional import gl_difference, gl_weights
from .identification import (
    FOCUSES,
    SOLVERS,
    FitHistory,
    FractionalTSRegressor,
    Settings,
    identify,
)
from .metrics import error_range, fit_percent, mse, report, rmse
from .model import FractionalTSModel, NotFittedError, RuleBase, SimulationDivergedError
from .monitoring import Logger, NullLogger, TensorBoardLogger, make_logger, read_scalars, read_tags
from .regressors import fractional_regressor, lag_regressor, max_lag, regressor_names
from .scheduler import GaussianScheduler

__version__ = "0.1.0"

# Figures need matplotlib, which costs more to import than the rest of the package: they are
# loaded on first use, so a model embedded in a controller never pays for them.
_LAZY = {name: "plots" for name in
         ("plot_alpha", "plot_fit", "plot_io", "plot_memberships", "save_figure")}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = [
    "EXCITATIONS",
    "FOCUSES",
    "NONLINEARITIES",
    "SKFCM",
    "SOLVERS",
    "FitHistory",
    "FractionalTSModel",
    "FractionalTSRegressor",
    "GLDifference",
    "GaussianScheduler",
    "IllConditionedWarning",
    "Interval",
    "Logger",
    "NotFittedError",
    "NullLogger",
    "Positive",
    "RuleBase",
    "SatisfactoryFCM",
    "Settings",
    "SimulationDivergedError",
    "TSConsequent",
    "Table",
    "TensorBoardLogger",
    "__version__",
    "academic_example",
    "error_range",
    "evaluate",
    "fcm",
    "fcm_membership",
    "fit_percent",
    "format_summary",
    "fractional_hammerstein",
    "fractional_narx",
    "fractional_regressor",
    "fuzzy_widths",
    "gl_difference",
    "gl_weights",
    "identify",
    "kmeans",
    "lag_regressor",
    "load_daisy",
    "load_io",
    "load_table",
    "make_logger",
    "max_lag",
    "mse",
    "plot_alpha",
    "plot_fit",
    "plot_io",
    "plot_memberships",
    "read_scalars",
    "read_tags",
    "regressor_names",
    "report",
    "rmse",
    "run_academic",
    "run_experiment",
    "satisfactory_candidates",
    "save_figure",
    "solve_consequents",
    "time_split",
]
