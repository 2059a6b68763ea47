"""How the cost depends on α with the rules fixed: the α profile (SPEC §4).

Shows whether the data determine α at all, and where a local search on α should start.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import torch
from torch import Tensor

from ..consequent import _solve_consequents
from ..model import FractionalTSModel
from ..simulate import SimulationDivergedError, free_run
from .run import TrainingData
from .simulation import WindowedResidual, long_held_out

__all__ = ["alpha_profile"]


@torch.no_grad()
def alpha_profile(
    model: FractionalTSModel,
    u: Tensor,
    y: Tensor,
    alphas: Sequence[float],
    *,
    holdout: float = 0.25,
    ridge: float = 1e-8,
) -> list[dict]:
    """One-step and free-run cost against α with the model's rules fixed and θ re-solved at
    each α.

    The consequents are refitted by least squares on the first ``1 - holdout`` of the rows; the
    one-step J is reported there (``fit``) and on the rest (``holdout``), and the free-run MSE
    over the held-out rows, warmed up by the measured past (``free_run``; ``None`` where the run
    diverges; on long data, beyond ``simulation.AUTO_MIN_ROWS`` fitted rows, the windows of
    :func:`~.simulation.long_held_out` over them, each after its whole measured past, as the
    fit scores them). Under white output noise the one-step profile's minimum is biased (the
    regressor holds noisy outputs), the free-run one is not. The model itself is left
    unchanged; grid values outside the model's ``alpha_bounds`` are skipped. With separate
    orders the grid moves the output's order α_y, the inputs' held where they are.

    Returns:
        One dict ``{"alpha", "fit", "holdout", "free_run"}`` per grid value.
    """
    probe = copy.deepcopy(model)
    # the probe works in deviations from the operating point, as the model does during a fit
    u, y = probe._check_io(u, y)
    probe.set_operating_point(0.0, 0.0)
    rows = y.shape[1] - probe.max_lag
    n_fit = round(rows * (1.0 - holdout))
    lo, hi = probe.gl.alpha_bounds
    data = TrainingData(u, y, n_fit, probe.max_lag)
    out = []
    at = probe.alpha.detach().clone()
    for a in alphas:
        if not lo < a < hi:
            continue
        if probe.separate_orders:
            at[0] = a
            probe.alpha = at
        else:
            probe.alpha = a
        phi, mu, target = probe.design(u, y)
        theta = _solve_consequents(
            phi[:, :n_fit], mu[:, :n_fit], target[:, :n_fit, 0], ridge=ridge, bias=probe.bias
        )
        probe.consequent.load_solution(theta)
        e = (target - probe.consequent(phi, mu))[..., 0]
        out.append(
            {
                "alpha": float(a),
                "fit": float(e[:, :n_fit].square().mean()),
                "holdout": float(e[:, n_fit:].square().mean()),
                "free_run": _held_out_free_run(probe, data),
            }
        )
    return out


def _held_out_free_run(model: FractionalTSModel, data: TrainingData) -> float | None:
    """Free-run MSE over the held-out rows from the measured past (deviation coordinates)."""
    held = long_held_out(data)
    if held is not None:
        residual = WindowedResidual(model)(data.u, data.y, *held)
        cost = float(residual.square().mean())
        return cost if math.isfinite(cost) else None
    t0 = data.starts[0]
    try:
        y_sim = free_run(model, data.u[:, t0:], y_init=data.y[:, :t0], u_init=data.u[:, :t0])
    except SimulationDivergedError:
        return None
    return float((data.y[:, t0:] - y_sim).square().mean())
