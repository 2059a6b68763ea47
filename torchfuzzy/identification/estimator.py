"""``FractionalTSRegressor``: :func:`identify` behind scikit-learn's estimator manners."""

from __future__ import annotations

import inspect
from typing import Any

import torch
from torch import Tensor

from .._checks import check_option
from ..model import FractionalTSModel, NotFittedError
from .pipeline import identify
from .settings import Settings, setting_fields

__all__ = ["FractionalTSRegressor"]

# identify's keywords that are not Settings but still belong to an estimator's parameters.
_RUNTIME = {"device": None, "dtype": torch.float64, "progress": None}


class FractionalTSRegressor:
    """scikit-learn style wrapper of :func:`identify` for users who do not write torch loops.

    ``__init__`` stores the settings only (every :class:`Settings` field, plus ``device``,
    ``dtype`` and ``progress``); ``get_params``/``set_params`` read and change them; ``fit``
    returns ``self``; fitted attributes end in ``_``: ``model_``, ``history_``, ``alpha_``,
    ``alpha_se_`` (its standard error on the training data, ``None`` where there is none:
    ``history_.alpha_uncertainty`` says why), ``orders_`` (every order: ``(α,)``, or with
    ``separate_orders`` ``(α_y, α_u1, …)``, ``alpha_`` then being α_y), ``n_rules_``.
    """

    def __init__(self, **params: Any) -> None:
        unknown = [k for k in params if k not in self._param_names()]
        if unknown:
            raise TypeError(
                f"unknown parameter(s) {', '.join(map(repr, unknown))} for "
                f"FractionalTSRegressor; valid names are {', '.join(self._param_names())}"
            )
        for name, default in self._defaults().items():
            setattr(self, name, params.get(name, default))

    @classmethod
    def _defaults(cls) -> dict[str, Any]:
        out = {name: default for name, default, *_ in setting_fields()}
        out.update(_RUNTIME)
        return out

    @classmethod
    def _param_names(cls) -> list[str]:
        return list(cls._defaults())

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The estimator's parameters (``deep`` is accepted for scikit-learn; nothing nests)."""
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: Any) -> FractionalTSRegressor:
        """Change parameters by name; unknown names are refused with the valid ones listed."""
        valid = self._param_names()
        for name, value in params.items():
            if name not in valid:
                raise ValueError(
                    f"invalid parameter {name!r} for FractionalTSRegressor; valid names are "
                    + ", ".join(valid)
                )
            setattr(self, name, value)
        return self

    def fit(self, u: Tensor, y: Tensor) -> FractionalTSRegressor:
        params = self.get_params()
        runtime = {k: params.pop(k) for k in ("device", "dtype", "progress")}
        self.model_, self.history_ = identify(u, y, Settings(**params), **runtime)
        self.alpha_ = float(self.model_.output_alpha.detach())  # α, or with separate orders α_y
        self.orders_ = tuple(self.model_.alpha.detach().reshape(-1).tolist())
        self.alpha_se_ = (self.history_.alpha_uncertainty or {}).get("se")
        self.n_rules_ = int(self.model_.n_rules)
        return self

    def _fitted(self) -> FractionalTSModel:
        if not hasattr(self, "model_"):
            raise NotFittedError(
                "this FractionalTSRegressor is not fitted yet: call fit(u, y) first"
            )
        return self.model_

    @torch.no_grad()
    def predict(self, u: Tensor, y: Tensor) -> Tensor:
        """One-step-ahead prediction (see :meth:`FractionalTSModel.forward`)."""
        return self._fitted()(u, y)

    @torch.no_grad()
    def simulate(
        self, u: Tensor, y_init: Tensor | None = None, u_init: Tensor | None = None
    ) -> Tensor:
        """Free-run simulation (see :meth:`FractionalTSModel.simulate`)."""
        return self._fitted().simulate(u, y_init, u_init)

    @torch.no_grad()
    def score(self, u: Tensor, y: Tensor, *, mode: str = "simulation") -> float:
        """Fit % on (u, y): ``mode="simulation"`` runs free from the first ``max_lag`` measured
        samples, ``"prediction"`` scores one-step predictions."""
        from ..metrics import fit_percent

        check_option(mode, ("prediction", "simulation"), "mode")
        model = self._fitted()
        u_t, y_t = model._validated(u, y)
        k0 = model.max_lag
        if mode == "prediction":
            y_hat = model(u_t, y_t)
        else:
            y_hat = model.simulate(u_t[:, k0:], y_t[:, :k0], u_t[:, :k0])
        return float(fit_percent(y_t[:, k0:], y_hat))


def _init_signature() -> inspect.Signature:
    params = [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD)]
    params += [
        inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default)
        for name, default in FractionalTSRegressor._defaults().items()
    ]
    return inspect.Signature(params)


# scikit-learn's get_params/clone read the parameter names from __init__'s signature.
FractionalTSRegressor.__init__.__signature__ = _init_signature()  # type: ignore[attr-defined]
