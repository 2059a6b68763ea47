"""What a stage minimises, and how it decides to stop.

A stage minimises the mean square of a residual module's output over some of its parameters,
packed into one flat vector (:class:`Packer`) so that Levenberg–Marquardt and ``jacfwd`` see a
function of a vector. :class:`Objective` pairs the rows it fits with the held-out rows its model
selection scores; :class:`EarlyStop` keeps the iterate with the best held-out cost.

Shape:
    residuals are ``(batch, rows)``: one row per regression row (one step) or per simulated
    step (free run); the fitted and held-out rows are a slice or a ``(batch, rows)`` boolean
    mask (recordings of different lengths, padded at the end).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.func import functional_call

from ..consequent import _solve_consequents
from ..distributed import mean_square
from ..model import FractionalTSModel
from ..simulate import SimulationDivergedError, free_run

__all__ = [
    "COST_TOL",
    "DIVERGED_AT_START",
    "HOLDOUT_STAGNATION",
    "MAX_ITER",
    "NOTHING_TO_OPTIMISE",
    "REL_TOL",
    "EarlyStop",
    "FreeRunResidual",
    "Objective",
    "OneStepResidual",
    "Packer",
    "free_run_names",
    "memberships",
    "nonlinear_names",
]

# Why a stage stopped (FitHistory.stop_reasons). Levenberg–Marquardt adds its own
# ("lam_max", "nonfinite_jacobian"); its "callback" is the held-out stop and is reported as such.
MAX_ITER = "max_iter"
REL_TOL = "rel_tol"
COST_TOL = "cost_tol"
HOLDOUT_STAGNATION = "holdout_stagnation"
NOTHING_TO_OPTIMISE = "nothing_to_optimise"
DIVERGED_AT_START = "diverged_at_start"
CALLBACK = "callback"

# sigmoid(±6) leaves 0.25 % of α's interval at each end: one-step J pushes α to a bound on some
# data (noise bias), and past this the gradient that the simulation stage needs to bring it back
# would vanish.
RAW_ALPHA_BOX = 6.0


class OneStepResidual(nn.Module):
    """One-step residuals y - ŷ, ``(batch, rows)``; with ``varpro`` θ is re-solved by LS on the
    fitted rows (``fit``, a ``(batch, rows)`` mask; the rest are held out) inside every
    evaluation."""

    def __init__(self, model: FractionalTSModel, ridge: float, varpro: bool, fit: Tensor) -> None:
        super().__init__()
        self.model = model
        self.ridge = ridge
        self.varpro = varpro
        self.fit = fit
        # Long data whose experiments all fit their first n rows: the fitted rows are a slice,
        # and ``fitted_only`` computes the memberships and ŷ over them alone (LM's Jacobian does
        # not need the held-out quarter); ``None`` otherwise, and on short data.
        n = int(fit[0].sum())
        prefix = torch.arange(fit.shape[1], device=fit.device) < n
        long = fit.shape[0] * fit.shape[1] > MEMBERSHIP_CHUNK
        self.head = n if long and bool((fit == prefix).all()) else None

    def forward(self, u: Tensor, y: Tensor, fitted_only: bool = False) -> Tensor:
        """The residuals of every row, ``(batch, rows)``; with ``fitted_only`` (where ``head``
        is set) those of the fitted rows, ``(batch, head)``."""
        m = self.model
        phi = m._regressors(u, y)
        target = y[:, m.max_lag :]
        if fitted_only:
            phi, target = phi[:, : self.head], target[:, : self.head]
        mu = memberships(m, phi)
        if self.varpro:
            if fitted_only:  # every row is fitted: the same rows, in the same order, as the mask's
                theta = _solve_consequents(phi, mu, target[..., 0], ridge=self.ridge, bias=m.bias)
            else:
                f = self.fit
                theta = _solve_consequents(
                    phi[f], mu[f], target[..., 0][f], ridge=self.ridge, bias=m.bias
                )
            if m.bias:
                phi = torch.cat([phi, phi.new_ones(*phi.shape[:-1], 1)], dim=-1)
            y_hat = (mu * (phi @ theta.T)).sum(-1, keepdim=True)
        else:
            y_hat = m.consequent(phi, mu)
        return (target - y_hat)[..., 0]


# Above this many regression rows (batch × time) the memberships are computed over chunks of
# this many time steps: the scheduler's (rows, rules, dims) intermediates, times jacfwd's tangents,
# are what set the prediction stage's peak memory on long data (3 GiB at 5e5 rows). Each row's
# memberships are its own, so the chunks give the same values; at or below it (every DaISy
# recording) the scheduler runs on all rows at once, as always.
MEMBERSHIP_CHUNK = 1 << 15


def memberships(model: FractionalTSModel, phi: Tensor) -> Tensor:
    """The normalised memberships of φ's rows, ``(batch, time, n_rules)``, in chunks of
    ``MEMBERSHIP_CHUNK`` time steps on long data."""
    batch, T = phi.shape[:2]
    if batch * T <= MEMBERSHIP_CHUNK:
        return model.scheduler(model._standardise(phi))
    step = max(1, MEMBERSHIP_CHUNK // batch)
    return torch.cat(
        [model.scheduler(model._standardise(phi[:, i : i + step])) for i in range(0, T, step)],
        dim=1,
    )


class FreeRunResidual(nn.Module):
    """Free-run residual y - ŷ_sim after the measured warm-up (u_w, y_w); a trial point that
    diverges gives an all-inf residual, which every solver rejects.

    With ``lengths`` (each experiment's steps of ``u``, padded at the end) experiments of one
    length run together and each stops at its end, so no run can diverge on padding; padded
    steps get a zero residual."""

    def __init__(self, model: FractionalTSModel) -> None:
        super().__init__()
        self.model = model

    def forward(
        self,
        u: Tensor,
        y: Tensor,
        u_w: Tensor,
        y_w: Tensor,
        lengths: Sequence[int] | None = None,
    ) -> Tensor:
        m = self.model
        try:
            if lengths is None:
                return (y - free_run(m, u, y_init=y_w, u_init=u_w))[..., 0]
            rows: list[Tensor] = [y.new_zeros(())] * y.shape[0]
            for n in sorted(set(lengths)):
                idx = [b for b, length in enumerate(lengths) if length == n]
                e = y[idx, :n] - free_run(m, u[idx, :n], y_init=y_w[idx], u_init=u_w[idx])
                e = torch.nn.functional.pad(e[..., 0], (0, y.shape[1] - n))
                for j, b in enumerate(idx):
                    rows[b] = e[j]
            return torch.stack(rows)
        except SimulationDivergedError:
            return torch.full(y.shape[:2], math.inf, dtype=y.dtype, device=y.device)


class Packer:
    """A flat vector view of some of a module's parameters (for LM and for jacfwd)."""

    def __init__(self, module: nn.Module, names: Sequence[str]) -> None:
        params = dict(module.named_parameters())
        self.module = module
        self.names = list(names)
        self.shapes = [params[n].shape for n in self.names]
        self.sizes = [math.prod(s) for s in self.shapes]

    def parameters(self) -> list[nn.Parameter]:
        params = dict(self.module.named_parameters())
        return [params[n] for n in self.names]

    def flat(self) -> Tensor:
        return torch.cat([p.detach().reshape(-1) for p in self.parameters()])

    def unflat(self, p: Tensor) -> dict[str, Tensor]:
        out, i = {}, 0
        for name, shape, size in zip(self.names, self.shapes, self.sizes):
            out[name] = p[i : i + size].reshape(shape)
            i += size
        return out

    def bounds(self, start: Tensor) -> tuple[Tensor, Tensor]:
        """Boxes for LM around the flat starting point ``start``: the raw order stays where the
        sigmoid is not saturated, or where it starts when that is further out (the structure
        search may start α at 1e-6 of its interval, an integer-order ARX; projecting that start
        into the box would move α at every trial point, and no step would ever be accepted)."""
        lo = torch.full_like(start, -math.inf)
        hi = torch.full_like(start, math.inf)
        i = 0
        for name, size in zip(self.names, self.sizes):
            if name.endswith("raw_alpha"):
                here = start[i : i + size]
                lo[i : i + size] = here.clamp(max=-RAW_ALPHA_BOX)
                hi[i : i + size] = here.clamp(min=RAW_ALPHA_BOX)
            i += size
        return lo, hi

    @torch.no_grad()
    def load(self, p: Tensor) -> None:
        for param, value in zip(self.parameters(), self.unflat(p).values()):
            param.copy_(value)


@dataclass
class Objective:
    """What a stage minimises: ``residual(*fit_args)[:, fit_rows]``; its model selection uses
    the mean square of ``residual(*hold_args)[:, hold_rows]``."""

    residual: nn.Module
    fit_args: tuple
    fit_rows: slice | Tensor
    hold_args: tuple
    hold_rows: slice | Tensor

    def fit(self, params: dict[str, Tensor] | None = None) -> Tensor:
        r = self.residual
        if isinstance(r, OneStepResidual) and r.head is not None and r.fit is self.fit_rows:
            return self._call(params, self.fit_args, {"fitted_only": True}).reshape(-1)
        return _take(self._call(params, self.fit_args), self.fit_rows)

    def fit_residuals(self, params: dict[str, Tensor] | None = None) -> Tensor:
        """The residual module's whole output on the fit arguments, detached (what :meth:`fit`
        takes its rows from, and what :meth:`costs` can be given)."""
        return self._call(params, self.fit_args).detach()

    def costs(
        self, params: dict[str, Tensor] | None = None, fitted: Tensor | None = None
    ) -> tuple[float, float]:
        """``(J on the fitted rows, J on the held-out rows)``, without gradients; ``fitted`` is
        :meth:`fit_residuals` at ``params`` when the caller has it (not evaluated again)."""
        with torch.no_grad():
            fit = self._call(params, self.fit_args) if fitted is None else fitted
            hold = fit if self.hold_args is self.fit_args else self._call(params, self.hold_args)
        return (
            float(mean_square(_take(fit, self.fit_rows))),
            float(mean_square(_take(hold, self.hold_rows))),
        )

    def _call(
        self, params: dict[str, Tensor] | None, args: tuple, kwargs: dict | None = None
    ) -> Tensor:
        if params is None:
            return self.residual(*args, **(kwargs or {}))
        return functional_call(self.residual, params, args, kwargs)


def _take(r: Tensor, rows: slice | Tensor) -> Tensor:
    """The residuals of some rows: a slice of every experiment's, or a boolean mask."""
    return r[:, rows] if isinstance(rows, slice) else r[rows]


class EarlyStop:
    """Keeps the parameters with the best held-out cost; says stop after ``patience`` misses."""

    def __init__(
        self, patience: int, params: Tensor, holdout: float, state: dict | None = None
    ) -> None:
        self.patience = patience
        self.best = holdout
        self.best_params = params.detach().clone()
        self.misses = 0
        self.improved = False  # whether any iterate beat the starting point
        if state is not None:
            self.best, self.misses = float(state["best"]), int(state["misses"])
            self.best_params = state["best_params"].to(params)
            self.improved = bool(state.get("improved", True))  # older checkpoints: no retry

    def update(self, params: Tensor, holdout: float) -> bool:
        if holdout < self.best:
            self.best, self.best_params, self.misses = holdout, params.detach().clone(), 0
            self.improved = True
        else:
            self.misses += 1
        return self.misses >= self.patience

    @property
    def exhausted(self) -> bool:
        return self.misses >= self.patience

    def state(self) -> dict:
        return {"best": self.best, "misses": self.misses, "best_params": self.best_params.cpu(),
                "improved": self.improved}


def free_run_names(learn_alpha: bool, learn_centers: bool) -> list[str]:
    """What the free-run stages (simulation, separate orders, refit) move, as names in their
    residual modules: the nonlinear parameters and θ."""
    return [f"model.{n}" for n in (*nonlinear_names(learn_alpha, learn_centers),
                                   "consequent.theta")]


def nonlinear_names(learn_alpha: bool, learn_centers: bool) -> list[str]:
    """The model parameters that the nonlinear stages move (θ aside)."""
    names = ["gl.raw_alpha"] if learn_alpha else []
    names.append("scheduler.raw_widths")
    if learn_centers:
        names.append("scheduler.centers_param")
    return names
