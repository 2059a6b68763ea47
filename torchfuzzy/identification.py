"""Identification of a fractional TS fuzzy model from data (SPEC §4, paper section 3.2, Table 1).

Pipeline, on the training data only:

1. Δ^α regressors at α0 and the standardised antecedent (training statistics kept as buffers).
2. Rules: SKFCM centres, initial widths and, with ``rules="auto"``, the rule count, scored by the
   one-step error on a held-out tail of the training data (never on test data).
3. Consequents θ by weighted global least squares (eq 20).
4. ``"prediction"`` stage: α and the log-widths (optionally the centres) by Levenberg–Marquardt
   on the one-step cost J (eqs 21–24), with θ re-solved by least squares inside every residual
   evaluation (variable projection), the Jacobian by autograd through the solve. Torch
   optimisers (Adam, L-BFGS) instead alternate steps on the same parameters with an LS refresh of
   θ every ``ls_every`` iterations.
5. ``"simulation"`` focus (the default) adds a refinement of α, widths and θ on the free-run
   error, backpropagated through :meth:`FractionalTSModel.simulate`: one-step J is biased by
   output noise, the simulation error is not.

Every stage accepts only finite steps, so the returned model is never NaN. ``checkpoint=`` writes
the full state every ``checkpoint_every`` iterations (atomically) and ``resume=`` continues from
such a file to the same result as an uninterrupted run.
"""

from __future__ import annotations

import copy
import math
import os
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torch.func import functional_call

from ._checks import as_io, check_option
from ._io import save_atomic
from .clustering import SKFCM, fcm, fuzzy_widths, kmeans, satisfactory_candidates
from .consequent import _solve_consequents
from .model import FractionalTSModel, SimulationDivergedError
from .optim import LMState, levenberg_marquardt

__all__ = ["FOCUSES", "SOLVERS", "FitHistory", "FractionalTSRegressor", "identify"]

SOLVERS = ("lm", "adam", "lbfgs")
FOCUSES = ("prediction", "simulation")
_CHECKPOINT_FORMAT = "torchfuzzy.identify-checkpoint"
_RAW_ALPHA_BOX = 6.0
_CHECKPOINT_VERSION = 1


@dataclass
class FitHistory:
    """What happened during :func:`identify`.

    Attributes:
        records: one dict per iteration: ``stage``, ``iteration``, ``cost`` (J on the training
            data for that stage), ``alpha``, and ``lam`` (LM damping) where it applies.
        rule_search: one dict per rule count SKFCM tried (``n_clusters``, ``score``, …).
        n_rules: the rule count used.
        stop_reasons: why each stage stopped.
        collapse: SKFCM's collapse report, or ``None``.
        fit_seconds: wall time of the whole fit (all stages, across resumptions).
    """

    records: list[dict] = field(default_factory=list)
    rule_search: list[dict] = field(default_factory=list)
    n_rules: int = 0
    stop_reasons: dict[str, str] = field(default_factory=dict)
    collapse: dict | None = None
    fit_seconds: float = 0.0

    def alpha_trace(self) -> list[float]:
        """α after each iteration, all stages in order."""
        return [r["alpha"] for r in self.records]

    def to_dict(self) -> dict:
        return asdict(self)


# -- residual modules: functional_call feeds them a flat parameter vector ----------------------
class _OneStepResidual(nn.Module):
    """One-step residuals y - ŷ, ``(batch, rows)``; with ``varpro`` θ is re-solved by LS on the
    first ``n_fit`` rows (the rest are held out) inside every evaluation."""

    def __init__(self, model: FractionalTSModel, ridge: float, varpro: bool, n_fit: int) -> None:
        super().__init__()
        self.model = model
        self.ridge = ridge
        self.varpro = varpro
        self.n_fit = n_fit

    def forward(self, u: Tensor, y: Tensor) -> Tensor:
        m = self.model
        phi = m._regressors(u, y)
        mu = m.scheduler(m._standardise(phi))
        target = y[:, m.max_lag :]
        if self.varpro:
            f = self.n_fit
            theta = _solve_consequents(
                phi[:, :f], mu[:, :f], target[:, :f, 0], ridge=self.ridge, bias=m.bias
            )
            if m.bias:
                phi = torch.cat([phi, phi.new_ones(*phi.shape[:-1], 1)], dim=-1)
            y_hat = (mu * (phi @ theta.T)).sum(-1, keepdim=True)
        else:
            y_hat = m.consequent(phi, mu)
        return (target - y_hat)[..., 0]


class _FreeRunResidual(nn.Module):
    """Free-run residual y - ŷ_sim; a divergent trial point gives an all-inf residual."""

    def __init__(self, model: FractionalTSModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, u: Tensor, y: Tensor, u_w: Tensor, y_w: Tensor) -> Tensor:
        m = self.model
        try:
            y_sim = m._simulate(u, y_w, u_w, m.scheduler, m.consequent, 100.0, None)
        except SimulationDivergedError:
            return torch.full(y.shape[:2], math.inf, dtype=y.dtype, device=y.device)
        return (y - y_sim)[..., 0]


class _Packer:
    """A flat vector view of some of a module's parameters (for LM and for jacfwd)."""

    def __init__(self, module: nn.Module, names: Sequence[str]) -> None:
        params = dict(module.named_parameters())
        self.module = module
        self.names = list(names)
        self.shapes = [params[n].shape for n in self.names]
        self.sizes = [math.prod(s) for s in self.shapes]

    def flat(self) -> Tensor:
        params = dict(self.module.named_parameters())
        return torch.cat([params[n].detach().reshape(-1) for n in self.names])

    def unflat(self, p: Tensor) -> dict[str, Tensor]:
        out, i = {}, 0
        for name, shape, size in zip(self.names, self.shapes, self.sizes):
            out[name] = p[i : i + size].reshape(shape)
            i += size
        return out

    def bounds(self, like: Tensor) -> tuple[Tensor, Tensor]:
        """Boxes for LM: the raw order stays where the sigmoid is not saturated."""
        lo = torch.full_like(like, -math.inf)
        hi = torch.full_like(like, math.inf)
        i = 0
        for name, size in zip(self.names, self.sizes):
            if name.endswith("raw_alpha"):
                # sigmoid(±6) leaves 0.25 % of the interval at each end: one-step J pushes α to a
                # bound on some data (noise bias), and past this the gradient that the simulation
                # stage needs to bring it back would vanish.
                lo[i : i + size], hi[i : i + size] = -_RAW_ALPHA_BOX, _RAW_ALPHA_BOX
            i += size
        return lo, hi

    @torch.no_grad()
    def load(self, p: Tensor) -> None:
        params = dict(self.module.named_parameters())
        for name, value in self.unflat(p).items():
            params[name].copy_(value)


# -- settings ----------------------------------------------------------------------------------
@dataclass
class _Settings:
    na: int = 3
    nb: int | tuple[int, ...] = 3
    nk: int | tuple[int, ...] = 1
    rules: int | str = "auto"
    alpha0: float = 0.5
    alpha_bounds: tuple[float, float] = (0.0, 1.5)
    learn_alpha: bool = True
    solver: str = "lm"
    sim_solver: str = "lm"
    focus: str = "simulation"
    bias: bool = False
    antecedent: tuple[int, ...] | None = None
    per_dimension_width: bool = False
    learn_centers: bool = False
    ridge: float = 1e-8
    holdout: float = 0.25
    max_rules: int = 20
    delta: float = 1.0
    alpha_w: float = 0.5
    max_iter: int = 50
    sim_max_iter: int = 30
    sim_window: int | None = None
    patience: int = 3
    rel_tol: float = 1e-6
    cost_tol: float = 0.0
    lr: float = 1e-2
    ls_every: int = 5
    seed: int = 0

    def __post_init__(self) -> None:
        # Sequences arrive as lists from a checkpoint or a user: store tuples, floats as floats.
        for name in ("nb", "nk", "alpha_bounds", "antecedent"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, int):
                setattr(self, name, tuple(value))
        for name in ("alpha0", "ridge", "holdout", "delta", "alpha_w", "rel_tol", "cost_tol", "lr"):
            setattr(self, name, float(getattr(self, name)))
        for name in ("learn_alpha", "bias", "per_dimension_width", "learn_centers"):
            setattr(self, name, bool(getattr(self, name)))

    def validate(self, n_rows: int, n_regressors: int) -> None:
        if not 0.0 < self.holdout < 1.0:
            raise ValueError(f"holdout must lie in (0, 1), got {self.holdout!r}")
        for name in ("max_iter", "sim_max_iter", "max_rules", "ls_every", "patience"):
            v = getattr(self, name)
            low = 0 if "iter" in name else 1
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name} must be an int >= {low}, got {v!r}")
        if self.sim_window is not None and (
            isinstance(self.sim_window, bool)
            or not isinstance(self.sim_window, int)
            or self.sim_window < 2
        ):
            raise ValueError(f"sim_window must be None or an int >= 2, got {self.sim_window!r}")
        if not (self.ridge >= 0 and math.isfinite(self.ridge)):
            raise ValueError(f"ridge must be finite and >= 0, got {self.ridge!r}")
        n_theta = n_regressors + int(self.bias)
        if self.rules == "auto":
            if self.max_rules * n_theta > n_rows:
                # Not an error: SKFCM stops earlier in practice; cap it at what the data allow.
                self.max_rules = max(1, n_rows // n_theta)
            return
        if isinstance(self.rules, bool) or not isinstance(self.rules, int) or self.rules < 1:
            raise ValueError(f"rules must be 'auto' or an int >= 1, got {self.rules!r}")
        if self.rules * n_theta > n_rows:
            raise ValueError(
                f"rules={self.rules} needs {self.rules * n_theta} consequent parameters but the "
                f"training data give only {n_rows} regression rows; use fewer rules, smaller "
                "orders, or more training data"
            )


# -- the stages --------------------------------------------------------------------------------
def _choose_rules(
    model: FractionalTSModel, u: Tensor, y: Tensor, s: _Settings, n_head: int
) -> tuple[Tensor, Tensor, list[dict], dict | None]:
    """Centres and widths from SKFCM (auto count) or from candidates → K-means → FCM, on the
    first ``n_head`` rows; an automatic count is scored on the rows after them."""
    with torch.no_grad():
        phi = model._regressors(u, y)
        Z_all = model._standardise(phi)
    Z_head = Z_all[:, :n_head].reshape(-1, Z_all.shape[-1])
    if s.rules == 1:
        return Z_head.mean(0, keepdim=True), Z_head.new_ones(1), [], None
    if s.rules != "auto":
        with warnings.catch_warnings():
            # δ ≈ 0 asks for exactly `rules` candidates: stopping at the cap is the intent.
            warnings.simplefilter("ignore", category=UserWarning)
            cand = satisfactory_candidates(
                Z_head, delta=1e-12, alpha_w=s.alpha_w, max_centers=int(s.rules)
            )
        km = kmeans(Z_head, cand.centers)
        res = fcm(Z_head, km.centers)
        return res.centers, fuzzy_widths(Z_head, res.centers, res.membership), [], None

    target = y[:, model.max_lag :]
    scratch = copy.deepcopy(model)

    def score(centers: Tensor, widths: Tensor) -> float:
        scratch.set_rules(centers, widths)
        with torch.no_grad():
            mu = scratch.scheduler(Z_all)
            theta = _solve_consequents(
                phi[:, :n_head],
                mu[:, :n_head],
                target[:, :n_head, 0],
                ridge=s.ridge,
                bias=scratch.bias,
            )
            scratch.consequent.load_solution(theta)
            y_hat = scratch.consequent(phi[:, n_head:], mu[:, n_head:])
            return float((target[:, n_head:] - y_hat).square().mean())

    sk = SKFCM(delta=s.delta, alpha_w=s.alpha_w, max_clusters=s.max_rules)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=UserWarning)  # reported in the history instead
        sk.fit(Z_head, score=score)
    return sk.cluster_centers_, sk.widths_, sk.history_, sk.collapse_


class _Run:
    """Mutable state of one identification: model, history, checkpointing, logging."""

    def __init__(
        self,
        model,
        history,
        settings,
        checkpoint,
        checkpoint_every,
        logger,
        callback,
        progress,
        validation,
    ):
        self.model = model
        self.history = history
        self.s = settings
        self.checkpoint = None if checkpoint is None else Path(checkpoint)
        self.checkpoint_every = checkpoint_every
        self.logger = logger
        self.callback = callback
        self.progress = progress
        self.validation = validation
        self.step = len(history.records)
        self.started = time.perf_counter()
        self.elapsed_before = history.fit_seconds

    def save(self, stage: str, stage_state: dict | None) -> None:
        if self.checkpoint is None:
            return
        self.history.fit_seconds = self.elapsed_before + time.perf_counter() - self.started
        save_atomic(
            {
                "format": _CHECKPOINT_FORMAT,
                "version": _CHECKPOINT_VERSION,
                "settings": asdict(self.s),
                "model_settings": self.model.settings(),
                "model_state": self.model.state_dict(),
                "history": self.history.to_dict(),
                "stage": stage,
                "stage_state": stage_state,
            },
            self.checkpoint,
        )

    def record(
        self,
        stage: str,
        iteration: int,
        cost: float,
        holdout: float,
        extra: dict,
        stage_state: Callable[[], dict | None],
    ) -> None:
        alpha = float(self.model.alpha.detach())
        rec = {
            "stage": stage,
            "iteration": iteration,
            "cost": cost,
            "holdout": holdout,
            "alpha": alpha,
            **extra,
        }
        self.history.records.append(rec)
        self.step += 1
        if self.logger is not None:
            widths = self.model.scheduler.widths.detach()
            scalars = {
                f"J/{stage}": cost,
                f"J_holdout/{stage}": holdout,
                "alpha": alpha,
                "widths/mean": float(widths.mean()),
                "widths/min": float(widths.min()),
                "rules": float(self.model.n_rules),
            }
            if "lam" in extra:
                scalars["lambda"] = extra["lam"]
            if self.validation is not None:
                scalars["J/validation"] = self.validation_cost()
            self.logger.scalars(self.step, scalars)
        if self.progress is not None:
            self.progress.set_postfix_str(f"{stage} J={cost:.4g} α={alpha:.4f}")
            self.progress.update(1)
        if self.checkpoint is not None and iteration % self.checkpoint_every == 0:
            state = stage_state()
            if state is not None:
                self.save(stage, state)
        if self.callback is not None:
            self.callback(rec)

    @torch.no_grad()
    def validation_cost(self) -> float:
        u_v, y_v = self.validation
        return float((y_v[:, self.model.max_lag :] - self.model(u_v, y_v)).square().mean())


class _EarlyStop:
    """Keeps the parameters with the best held-out cost; says stop after ``patience`` misses."""

    def __init__(
        self, patience: int, params: Tensor, holdout: float, state: dict | None = None
    ) -> None:
        self.patience = patience
        self.best = holdout
        self.best_params = params.detach().clone()
        self.misses = 0
        if state is not None:
            self.best, self.misses = float(state["best"]), int(state["misses"])
            self.best_params = state["best_params"].to(params)

    def update(self, params: Tensor, holdout: float) -> bool:
        if holdout < self.best:
            self.best, self.best_params, self.misses = holdout, params.detach().clone(), 0
        else:
            self.misses += 1
        return self.misses >= self.patience

    def state(self) -> dict:
        return {"best": self.best, "misses": self.misses, "best_params": self.best_params.cpu()}


@dataclass
class _Objective:
    """What a stage minimises: ``residual(*fit_args)[:, fit_rows]``; its model selection uses
    the mean square of ``residual(*hold_args)[:, hold_rows]``."""

    residual: nn.Module
    fit_args: tuple
    fit_rows: slice
    hold_args: tuple
    hold_rows: slice

    def fit(self, params: dict[str, Tensor] | None = None) -> Tensor:
        r = self._call(params, self.fit_args)
        return r[:, self.fit_rows]

    def costs(self, params: dict[str, Tensor] | None = None) -> tuple[float, float]:
        with torch.no_grad():
            fit = self._call(params, self.fit_args)
            hold = fit if self.hold_args is self.fit_args else self._call(params, self.hold_args)
        return (
            float(fit[:, self.fit_rows].square().mean()),
            float(hold[:, self.hold_rows].square().mean()),
        )

    def _call(self, params: dict[str, Tensor] | None, args: tuple) -> Tensor:
        if params is None:
            return self.residual(*args)
        return functional_call(self.residual, params, args)


def _optimise(
    run: _Run,
    stage: str,
    solver: str,
    objective: _Objective,
    names: list[str],
    max_iter: int,
    stage_state: dict | None,
    refresh: Callable[[], None] | None = None,
) -> str:
    """Minimise the mean square of the objective's fit residuals over the named parameters.

    The parameters with the lowest held-out cost are kept, and the stage ends after
    ``patience`` iterations without a new best.
    """
    s = run.s
    packer = _Packer(objective.residual, names)
    p0 = packer.flat()
    cost0, hold0 = objective.costs()
    stopper = _EarlyStop(
        s.patience, p0, hold0, None if stage_state is None else stage_state["early_stop"]
    )
    if stage_state is None:  # the starting point, so that traces begin at alpha0
        run.record(stage, 0, cost0, hold0, {}, lambda: None)
    else:
        # A checkpoint written on the iteration that ended the stage resumes to the same end.
        done = (stage_state.get("lm") or {}).get("done") or stage_state.get("done")
        if done is None and stopper.misses >= s.patience:
            done = "callback"
        if done is not None:
            packer.load(stopper.best_params)
            return "holdout_stagnation" if done == "callback" else done

    def observe(p: Tensor) -> tuple[float, float, bool]:
        cost, hold = objective.costs(packer.unflat(p))
        return cost, hold, stopper.update(p, hold)

    if solver == "lm":

        def fn(p: Tensor) -> Tensor:
            return objective.fit(packer.unflat(p)).reshape(-1)

        def callback(st: LMState) -> bool:
            cost, hold, stop = observe(st.params)
            last = st.history[-1]
            packer.load(st.params)
            run.record(
                stage,
                st.iteration,
                cost,
                hold,
                {"lam": last["lam"], "accepted": last["accepted"]},
                lambda: {"lm": st.to_dict(), "early_stop": stopper.state()},
            )
            return stop

        state = None
        if stage_state is not None:
            state = LMState.from_dict(stage_state["lm"], like=p0)
        reason = levenberg_marquardt(
            fn,
            p0,
            bounds=packer.bounds(p0),
            max_iter=max_iter,
            rel_tol=s.rel_tol,
            cost_tol=s.cost_tol,
            state=state,
            callback=callback,
        ).reason
    else:
        reason = _torch_loop(
            run,
            stage,
            solver,
            objective,
            packer,
            max_iter,
            stage_state,
            observe,
            stopper,
            refresh,
        )
    if reason == "callback":
        reason = "holdout_stagnation"
    packer.load(stopper.best_params)
    return reason


def _torch_loop(
    run, stage, solver, objective, packer, max_iter, stage_state, observe, stopper, refresh
) -> str:
    """Adam or L-BFGS on the packed parameters; a non-finite step is reverted."""
    s = run.s
    params = [dict(objective.residual.named_parameters())[n] for n in packer.names]
    if solver == "adam":
        opt: torch.optim.Optimizer = torch.optim.Adam(params, lr=s.lr)
    else:
        # LBFGS's default absolute tolerances (1e-7 on the gradient) would end the stage at
        # once on data of small amplitude (robot-arm costs are ~1e-5): stopping is ours.
        opt = torch.optim.LBFGS(
            params,
            lr=1.0,
            max_iter=5,
            history_size=20,
            line_search_fn="strong_wolfe",
            tolerance_grad=0.0,
            tolerance_change=0.0,
        )
    start, previous = 0, math.inf
    if stage_state is not None:
        opt.load_state_dict(stage_state["optimizer"])
        start, previous = int(stage_state["iteration"]), float(stage_state["previous"])

    def closure() -> Tensor:
        opt.zero_grad()
        loss = objective.fit().square().mean()
        if torch.isfinite(loss):
            loss.backward()
        return loss

    for it in range(start, max_iter):
        if refresh is not None and it % s.ls_every == 0:
            refresh()
        saved = packer.flat()
        opt.step(closure)
        cost, hold, stop = observe(packer.flat())
        if not math.isfinite(cost):
            packer.load(saved)
            for group in opt.param_groups:
                group["lr"] *= 0.5
            cost, hold, stop = observe(saved)
        done = None
        if stop:
            done = "callback"
        elif cost <= s.cost_tol:
            done = "cost_tol"
        elif (
            solver == "lbfgs"
            and math.isfinite(previous)
            and (previous - cost < s.rel_tol * previous)
        ):
            done = "rel_tol"
        previous = cost
        run.record(
            stage,
            it + 1,
            cost,
            hold,
            {},
            lambda it=it, done=done, previous=previous: {
                "optimizer": opt.state_dict(),
                "iteration": it + 1,
                "previous": previous,
                "early_stop": stopper.state(),
                "done": done,
            },
        )
        if done is not None:
            return done
    return "max_iter"


def _prediction_stage(run: _Run, u: Tensor, y: Tensor, n_fit: int, stage_state: dict | None) -> str:
    m, s = run.model, run.s
    names = [f"model.{n}" for n in _nonlinear_names(s)]
    varpro = s.solver == "lm"
    residual = _OneStepResidual(m, s.ridge, varpro=varpro, n_fit=n_fit)
    if not names:
        return "nothing_to_optimise"

    def refit_head() -> None:  # the LS step of the alternating (torch optimiser) scheme
        with torch.no_grad():
            phi, mu, target = m.design(u, y)
            theta = _solve_consequents(
                phi[:, :n_fit], mu[:, :n_fit], target[:, :n_fit, 0], ridge=s.ridge, bias=m.bias
            )
            m.consequent.load_solution(theta)

    if not varpro and stage_state is None:
        refit_head()
    args = (u, y)
    objective = _Objective(residual, args, slice(0, n_fit), args, slice(n_fit, None))
    reason = _optimise(
        run,
        "prediction",
        s.solver,
        objective,
        names,
        s.max_iter,
        stage_state,
        refresh=None if varpro else refit_head,
    )
    m.fit_consequents(u, y, ridge=s.ridge)
    return reason


def _windows(u: Tensor, y: Tensor, k0: int, n_fit: int, width: int) -> tuple[Tensor, ...]:
    """Overlapping free-run windows inside the fitted rows, each with its whole measured past as
    warm-up (zero-padded in front to one length, which is the GL zero history), so the batch of
    short runs keeps the long memory exactly."""
    last = k0 + n_fit - width
    starts = list(range(k0, last + 1, max(1, width // 2))) or [k0]
    if starts[-1] != last and last > k0:
        starts.append(last)
    width = min(width, n_fit)
    T0 = starts[-1]
    pieces: list[list[Tensor]] = [[], [], [], []]
    for b in range(u.shape[0]):
        for t in starts:
            pad = T0 - t
            pieces[0].append(u[b, t : t + width])
            pieces[1].append(y[b, t : t + width])
            pieces[2].append(torch.nn.functional.pad(u[b, :t], (0, 0, pad, 0)))
            pieces[3].append(torch.nn.functional.pad(y[b, :t], (0, 0, pad, 0)))
    return tuple(torch.stack(p) for p in pieces)


def _simulation_stage(run: _Run, u: Tensor, y: Tensor, n_fit: int, stage_state: dict | None) -> str:
    m, s = run.model, run.s
    k0 = m.max_lag
    full = (u[:, k0:], y[:, k0:], u[:, :k0], y[:, :k0])
    residual = _FreeRunResidual(m)
    with torch.no_grad():
        if not bool(torch.isfinite(residual(*full)).all()):
            warnings.warn(
                "the prediction-stage model diverges in free run on the training data; "
                "the simulation refinement is skipped",
                RuntimeWarning,
                stacklevel=3,
            )
            return "diverged_at_start"
    if s.sim_window is None or s.sim_window >= n_fit:
        objective = _Objective(residual, full, slice(0, n_fit), full, slice(n_fit, None))
    else:
        windows = _windows(u, y, k0, n_fit, s.sim_window)
        objective = _Objective(residual, windows, slice(None), full, slice(n_fit, None))
    names = [f"model.{n}" for n in (*_nonlinear_names(s), "consequent.theta")]
    return _optimise(run, "simulation", s.sim_solver, objective, names, s.sim_max_iter, stage_state)


def _nonlinear_names(s: _Settings) -> list[str]:
    names = ["gl.raw_alpha"] if s.learn_alpha else []
    names.append("scheduler.raw_widths")
    if s.learn_centers:
        names.append("scheduler.centers_param")
    return names


def identify(
    u: Tensor,
    y: Tensor,
    *,
    na: int = 3,
    nb: int | Sequence[int] = 3,
    nk: int | Sequence[int] = 1,
    rules: int | str = "auto",
    alpha0: float = 0.5,
    alpha_bounds: tuple[float, float] = (0.0, 1.5),
    learn_alpha: bool = True,
    solver: str = "lm",
    sim_solver: str = "lm",
    focus: str = "simulation",
    bias: bool = False,
    antecedent: Sequence[int] | None = None,
    per_dimension_width: bool = False,
    learn_centers: bool = False,
    ridge: float = 1e-8,
    holdout: float = 0.25,
    max_rules: int = 20,
    delta: float = 1.0,
    alpha_w: float = 0.5,
    max_iter: int = 50,
    sim_max_iter: int = 30,
    sim_window: int | None = None,
    patience: int = 3,
    rel_tol: float = 1e-6,
    cost_tol: float = 0.0,
    lr: float = 1e-2,
    ls_every: int = 5,
    seed: int = 0,
    device: str | torch.device | None = None,
    dtype: torch.dtype = torch.float64,
    validation: tuple[Tensor, Tensor] | None = None,
    logger: Any = None,
    checkpoint: str | os.PathLike | None = None,
    checkpoint_every: int = 1,
    resume: str | os.PathLike | None = None,
    progress: bool | None = None,
    callback: Callable[[dict], None] | None = None,
) -> tuple[FractionalTSModel, FitHistory]:
    """Fit a fractional TS fuzzy model to training data (module docstring for the pipeline).

    Args:
        u: training inputs ``(batch, time, n_inputs)``, ``(time, n_inputs)`` or ``(time,)``.
        y: training output ``(batch, time, 1)``, ``(time, 1)`` or ``(time,)``.
        na, nb, nk: output lags, input lags, input delays (nb, nk per input or shared).
        rules: ``"auto"`` (SKFCM picks the count) or a fixed number of rules.
        alpha0: initial α, strictly inside ``alpha_bounds``.
        alpha_bounds: the open interval of α.
        learn_alpha: ``False`` keeps α = alpha0 (a known order; α0 = 0 with bounds around 0 is
            an integer-order ARX-type model).
        solver: the prediction stage's solver, ``"lm"`` (Levenberg–Marquardt with variable
            projection), ``"adam"`` or ``"lbfgs"`` (alternating with LS refreshes of θ).
        sim_solver: the simulation stage's solver. ``"lm"`` (default) takes a forward-mode
            Jacobian of the whole free run and rejects trial points that diverge, which near an
            unstable model is what keeps it moving; ``"adam"``/``"lbfgs"`` need one reverse pass
            per evaluation (cheaper with many consequents, but a diverging trial point stalls
            L-BFGS's line search).
        focus: ``"prediction"`` (the paper's one-step J) or ``"simulation"`` (prediction stage,
            then a free-run refinement of α, widths and θ).
        bias: a constant per rule.
        antecedent: φ columns used as the antecedent (default all).
        per_dimension_width: one width per rule and dimension.
        learn_centers: refine the centres too.
        ridge: relative ridge of the LS solve.
        holdout: fraction of the training rows (the last ones) held out: rule counts are scored
            on them and each stage keeps the parameters with the lowest held-out cost.
        max_rules: cap of the SKFCM growth.
        delta, alpha_w: the satisfactory-FCM candidate search (standardised units).
        max_iter: iteration cap of the prediction stage.
        sim_max_iter: iteration cap of the simulation stage.
        sim_window: fit the simulation stage on overlapping free runs of this many steps
            (stride half of it), each warmed up by its whole measured past, instead of one run
            over the whole training data: the same long memory, a shorter recursion to
            differentiate. ``None`` (default): one run. Model selection always uses the held-out
            tail of the full free run.
        patience: a stage ends after this many iterations without a new best held-out cost.
        rel_tol, cost_tol: stop when J improves by less than ``rel_tol·J`` or falls below
            ``cost_tol``.
        lr: Adam's learning rate.
        ls_every: with a torch optimiser, refresh θ by least squares every this many steps.
        seed: seeds torch's generator for the fit (the default pipeline draws nothing).
        device, dtype: where and in which precision to fit (default: the data's device, float64).
        validation: optional ``(u, y)`` whose one-step J is logged each iteration (monitoring
            only; nothing is decided on it).
        logger: a :class:`torchfuzzy.monitoring.Logger` (e.g. TensorBoardLogger), or ``None``.
        checkpoint: file written every ``checkpoint_every`` iterations (atomically).
        resume: a checkpoint file to continue from; the other settings are taken from it.
        progress: show a tqdm bar (``None``: only when stderr is a terminal).
        callback: called with each iteration's record (raising interrupts the fit).

    Returns:
        ``(model, history)``: the fitted :class:`FractionalTSModel` and a :class:`FitHistory`.

    Raises:
        TypeError, ValueError: bad data (NaN, mismatched shapes, too short), an unknown solver or
            focus (the valid names are listed), alpha0 outside its bounds, more rules than the
            data allow, a bad holdout.
    """
    u_t, y_t = as_io(u, y)
    device = u_t.device if device is None else torch.device(device)
    u_t, y_t = u_t.to(device=device, dtype=dtype), y_t.to(device=device, dtype=dtype)
    val = None
    if validation is not None:
        u_v, y_v = as_io(*validation, u_name="validation u", y_name="validation y")
        val = (u_v.to(device=device, dtype=dtype), y_v.to(device=device, dtype=dtype))

    ckpt = None
    if resume is not None:
        ckpt = _load_checkpoint(resume)
        s = _Settings(**ckpt["settings"])
    else:
        given = locals()
        s = _Settings(**{f.name: given[f.name] for f in fields(_Settings)})
    check_option(s.solver, SOLVERS, "solver")
    check_option(s.sim_solver, SOLVERS, "sim_solver")
    check_option(s.focus, FOCUSES, "focus")
    lo, hi = s.alpha_bounds
    if not (lo < s.alpha0 < hi):
        raise ValueError(
            f"alpha0={s.alpha0} must lie strictly inside alpha_bounds=({lo}, {hi}); "
            "choose another alpha0 or widen the bounds"
        )
    model = FractionalTSModel(
        u_t.shape[-1],
        s.na,
        s.nb,
        s.nk,
        alpha=s.alpha0,
        alpha_bounds=s.alpha_bounds,
        bias=s.bias,
        antecedent=s.antecedent,
        per_dimension_width=s.per_dimension_width,
        learn_centers=s.learn_centers,
    ).to(device=device, dtype=dtype)
    rows = u_t.shape[1] - model.max_lag
    n_fit = round(rows * (1.0 - s.holdout))
    if rows < 4 or not 1 <= n_fit < rows:
        raise ValueError(
            f"the training data have {u_t.shape[1]} samples, {rows} regression rows after the "
            f"lags (max_lag={model.max_lag}); with holdout={s.holdout} that leaves {n_fit} to fit "
            f"and {rows - n_fit} to hold out. Use more data, smaller orders or another holdout."
        )
    s.validate(u_t.shape[0] * n_fit, model.n_regressors)
    torch.manual_seed(s.seed)

    history = FitHistory()
    if ckpt is None:
        model.fit_standardization(u_t, y_t)
        centers, widths, search, collapse = _choose_rules(model, u_t, y_t, s, n_fit)
        model.set_rules(centers, widths)
        model.fit_consequents(u_t, y_t, ridge=s.ridge)
        history.rule_search, history.collapse = search, collapse
        stage, stage_state = "prediction", None
    else:
        written = ckpt["model_settings"]["n_inputs"]
        if written != u_t.shape[-1]:
            raise ValueError(
                f"{resume}: the checkpoint was written for {written} input(s) but the data have "
                f"{u_t.shape[-1]}; resume with the data of the interrupted fit"
            )
        try:
            model.set_rules(
                torch.zeros(ckpt["model_settings"]["n_rules"], model.n_antecedents, dtype=dtype)
            )
            model.load_state_dict(ckpt["model_state"])
        except (RuntimeError, KeyError) as err:
            raise ValueError(
                f"{resume}: the checkpoint's model does not match its settings or these data: {err}"
            ) from err
        h = ckpt["history"]
        history = FitHistory(**h)
        stage, stage_state = ckpt["stage"], ckpt["stage_state"]
    history.n_rules = int(model.n_rules)

    show = progress if progress is not None else _stderr_is_tty()
    bar = None
    if show:
        from tqdm.auto import tqdm

        total = s.max_iter + (s.sim_max_iter if s.focus == "simulation" else 0)
        bar = tqdm(total=total, desc="identify", leave=False)
    run = _Run(
        model, history, s, checkpoint, max(1, int(checkpoint_every)), logger, callback, bar, val
    )
    try:
        if stage == "prediction":
            if s.max_iter > 0:
                history.stop_reasons["prediction"] = _prediction_stage(
                    run, u_t, y_t, n_fit, stage_state
                )
            stage, stage_state = "simulation", None
            run.save(stage, None)
        if stage == "simulation" and s.focus == "simulation" and s.sim_max_iter > 0:
            history.stop_reasons["simulation"] = _simulation_stage(
                run, u_t, y_t, n_fit, stage_state
            )
        run.save("done", None)
    finally:
        if bar is not None:
            bar.close()
    history.fit_seconds = run.elapsed_before + time.perf_counter() - run.started
    model.zero_grad(set_to_none=True)
    return model, history


def _load_checkpoint(path: str | os.PathLike) -> dict:
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as err:  # torch.load raises many types on a corrupt file
        raise ValueError(
            f"{path!s} is not a readable identification checkpoint ({type(err).__name__}: {err})"
        ) from err
    if not isinstance(obj, dict) or obj.get("format") != _CHECKPOINT_FORMAT:
        raise ValueError(
            f"{path!s} is not an identification checkpoint (written by identify(checkpoint=...))"
        )
    if obj.get("version") != _CHECKPOINT_VERSION:
        raise ValueError(
            f"{path!s} has checkpoint version {obj.get('version')!r}; this "
            f"torchfuzzy reads version {_CHECKPOINT_VERSION}"
        )
    return obj


def _stderr_is_tty() -> bool:
    import sys

    return bool(getattr(sys.stderr, "isatty", lambda: False)())


class FractionalTSRegressor:
    """scikit-learn style wrapper of :func:`identify` for users who do not write torch loops.

    ``__init__`` stores settings only (any keyword of :func:`identify`); ``fit`` returns
    ``self``; fitted attributes end in ``_``: ``model_``, ``history_``, ``alpha_``,
    ``n_rules_``.
    """

    def __init__(self, **settings: Any) -> None:
        self.settings = settings

    def get_params(self) -> dict:
        return dict(self.settings)

    def fit(self, u: Tensor, y: Tensor) -> FractionalTSRegressor:
        self.model_, self.history_ = identify(u, y, **self.settings)
        self.alpha_ = float(self.model_.alpha.detach())
        self.n_rules_ = int(self.model_.n_rules)
        return self

    def _fitted(self) -> FractionalTSModel:
        if not hasattr(self, "model_"):
            raise ValueError("this FractionalTSRegressor is not fitted yet: call fit(u, y) first")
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
        from .metrics import fit_percent

        check_option(mode, ("prediction", "simulation"), "mode")
        model = self._fitted()
        u_t, y_t = model._check_io(u, y)
        k0 = model.max_lag
        if mode == "prediction":
            y_hat = model(u_t, y_t)
        else:
            y_hat = model.simulate(u_t[:, k0:], y_t[:, :k0], u_t[:, :k0])
        return float(fit_percent(y_t[:, k0:], y_hat))
