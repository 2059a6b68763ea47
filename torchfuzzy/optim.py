"""Levenberg–Marquardt on a residual function of a flat parameter vector (paper eqs 21–24).

The residual function is pure (tensor in, tensor out), so the Jacobian comes from forward-mode
autograd (``torch.func.jacfwd``: one vectorised pass for all parameters, which is cheap because
there are few of them: α and the widths). Functions that ``vmap`` cannot trace (data-dependent
control flow, such as a Cholesky-to-lstsq fallback) fall back to reverse mode.

Damping is the standard one (SPEC §4: the paper's Table 1 prints it backwards): λ shrinks after a
step that lowers J and grows after one that does not, and a step is only accepted when it lowers J
to a finite value, so the cost never increases and the parameters never become NaN.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

from .distributed import all_any, all_sum, mean_square

__all__ = ["LMResult", "LMState", "levenberg_marquardt", "residual_jacobian"]


@dataclass
class LMState:
    """Everything needed to continue a run exactly where it stopped (for checkpoints)."""

    params: Tensor
    lam: float
    iteration: int = 0
    cost: float = math.inf
    history: list[dict] = field(default_factory=list)
    # Why the run ended, set before the last callback so that a checkpoint written there
    # resumes to "finished" rather than to one more iteration.
    done: str | None = None

    def to_dict(self) -> dict:
        return {
            "params": self.params.detach().cpu(),
            "lam": self.lam,
            "iteration": self.iteration,
            "cost": self.cost,
            "history": list(self.history),
            "done": self.done,
        }

    @classmethod
    def from_dict(cls, d: dict, *, like: Tensor) -> LMState:
        return cls(
            d["params"].to(dtype=like.dtype, device=like.device),
            float(d["lam"]),
            int(d["iteration"]),
            float(d["cost"]),
            list(d["history"]),
            d.get("done"),
        )


@dataclass
class LMResult:
    """The outcome: final parameters, cost J = mean(r²), why it stopped, and the history."""

    params: Tensor
    cost: float
    n_iter: int
    reason: str
    history: list[dict]
    state: LMState


def residual_jacobian(fn: Callable[[Tensor], Tensor], params: Tensor) -> Tensor:
    """∂r/∂p, ``(n_residuals, n_params)``: forward mode, reverse mode where vmap cannot trace."""
    try:
        with warnings.catch_warnings():
            # torch.func registers its decompositions through the deprecated torch.jit.script on
            # first use: torch's own notice, nothing the caller can act on.
            warnings.filterwarnings(
                "ignore",
                message=r".*torch\.jit\.script.* is deprecated",
                category=DeprecationWarning,
            )
            warnings.filterwarnings(
                "ignore", message=r".*torch\.jit\.script.* is deprecated", category=FutureWarning
            )
            return torch.func.jacfwd(fn)(params)
    except RuntimeError:
        return torch.autograd.functional.jacobian(fn, params, vectorize=False)


def _cost(r: Tensor) -> float:
    value = float(mean_square(r.detach()))
    return value if math.isfinite(value) else math.inf


def levenberg_marquardt(
    fn: Callable[[Tensor], Tensor],
    params: Tensor,
    *,
    max_iter: int = 50,
    cost_tol: float = 0.0,
    rel_tol: float = 1e-6,
    lam: float = 1e-2,
    lam_down: float = 0.3,
    lam_up: float = 10.0,
    lam_max: float = 1e10,
    bounds: tuple[Tensor, Tensor] | None = None,
    state: LMState | None = None,
    callback: Callable[[LMState], bool | None] | None = None,
    evaluate: Callable[[Tensor], Tensor] | None = None,
) -> LMResult:
    """Minimise J(p) = mean(fn(p)²) by Levenberg–Marquardt (Marquardt's diagonal scaling).

    Args:
        fn: residual function ``p ↦ r``, ``(n_params,)`` → ``(n_residuals,)``, differentiable.
            Inside :func:`torchfuzzy.distributed.sharded` it returns this process's residuals:
            J is pooled over every process's, and JᵀJ and Jᵀr are summed over the processes.
        params: starting point.
        max_iter: cap on accepted-or-rejected Jacobian evaluations.
        cost_tol: stop once J <= cost_tol.
        rel_tol: stop once an accepted step lowers J by less than ``rel_tol·J``.
        lam: initial damping λ; ``lam_down``/``lam_up`` scale it after a good/bad step.
        lam_max: give up (converged as far as it can) when λ exceeds this.
        bounds: optional ``(lower, upper)`` boxes for the parameters; trial points are projected
            onto them (keeps a bounded parameter off a saturated region of its bijection).
        state: an :class:`LMState` to resume from (then ``params`` and ``lam`` are ignored).
        callback: called with the state after every iteration (logging, checkpoints, early
            stopping); returning ``True`` stops the run (reason ``"callback"``), raising
            interrupts it, and the last state it saw resumes it exactly.
        evaluate: ``fn`` without derivatives, for the costs of the start and the trial points
            (default ``fn``; the same values: a caller may keep what it computes).

    Returns:
        :class:`LMResult`.

    Raises:
        ValueError: the starting cost is not finite.
    """
    if state is None:
        state = LMState(params.detach().clone(), float(lam))
    evaluate = fn if evaluate is None else evaluate
    p = state.params
    r = evaluate(p).detach()
    cost = _cost(r)
    if not math.isfinite(cost):
        raise ValueError(
            "the cost at the starting point is not finite; check the data and the "
            "initial parameters"
        )
    state.cost = cost
    reason = state.done or "max_iter"
    while state.done is None and state.iteration < max_iter:
        if cost <= cost_tol:
            reason = "cost_tol"
            break
        J = residual_jacobian(fn, p).detach()
        if all_any(not bool(torch.isfinite(J).all()), like=J):
            warnings.warn(
                "non-finite Jacobian: Levenberg–Marquardt stops at the last good point",
                RuntimeWarning,
                stacklevel=2,
            )
            reason = "nonfinite_jacobian"
            break
        # Sharded: only the normal equations travel, never residuals or Jacobian rows.
        g = all_sum(J.T @ r)
        H = all_sum(J.T @ J)
        # Marquardt's scaling, per parameter: the parameters have different units (θ of the
        # y-lags, θ of the u-lags, raw α), so a floor relative to the largest diagonal would
        # undamp the small-unit ones once y is in Pa. Only an exactly dead direction gets 1.
        diag = H.diagonal()
        scale = torch.where(diag > 0, diag, torch.ones_like(diag))
        accepted = False
        lam_now = state.lam
        while lam_now <= lam_max:
            A = H + lam_now * torch.diag(scale)
            step = torch.linalg.solve(A, -g)
            p_new = p + step
            if bounds is not None:
                p_new = torch.maximum(torch.minimum(p_new, bounds[1]), bounds[0])
            r_new = evaluate(p_new).detach()
            cost_new = _cost(r_new)
            if cost_new < cost:
                accepted = True
                break
            lam_now *= lam_up
        state.iteration += 1
        if not accepted:
            state.lam = lam_now
            state.history.append(
                {"iteration": state.iteration, "cost": cost, "lam": lam_now, "accepted": False}
            )
            reason = state.done = "lam_max"
            if callback is not None:
                callback(state)
            break
        improvement = (cost - cost_new) / cost
        p, r, cost = p_new, r_new, cost_new
        state.params, state.cost, state.lam = p, cost, max(lam_now * lam_down, 1e-12)
        state.history.append(
            {"iteration": state.iteration, "cost": cost, "lam": lam_now, "accepted": True}
        )
        if improvement < rel_tol:
            state.done = "rel_tol"
        if callback is not None and callback(state):
            state.done = state.done or "callback"
        if state.done is not None:
            reason = state.done
            break
    return LMResult(p, cost, state.iteration, reason, state.history, state)
