"""How closely the data determine α: its standard error from the free run's sensitivities.

The simulation stage fits the output error, y(k) = ŷ_sim(k; p) + e(k). With e white, the
estimate p̂ of the parameters a fit moves (α, every rule's θ and, with several rules, the
widths, and the centres where they are learnt) has the asymptotic covariance
σ² (ΨᵀΨ)⁻¹, Ψ = ∂ŷ_sim/∂p over the scored rows and σ² = Σ e² / (N − rank Ψ): the
prediction-error method's covariance (Ljung, *System Identification*, 2nd ed., §9.3), what
MATLAB's ``getcov`` gives an ``oe`` model. α's variance is the (α, α) entry: it carries α's
trade-off with the other parameters, so where more lags than the plant's let the AR
coefficients stand in for α, the standard error grows.

It is a noise figure, exact only asymptotically and where the model class contains the system:
it knows nothing of a structure that is wrong (more lags, a basis that only approximates the
nonlinearity), whose bias can exceed it several times (BENCHMARKS.md, the known-truth suite),
and correlated residuals make it optimistic.

Rows: every recording's samples from ``max_lag`` on, run free from its measured warm-up. Where a
recording has more than ``simulation.AUTO_MIN_ROWS`` of them, the sensitivities come from
``AUTO_MAX_WINDOWS`` windows of ``AUTO_WIDTH`` steps spread over each recording (multiple
shooting, as the simulation stage fits them), and their information is scaled to the
recording's rows, so the cost does not grow with the length. Across processes every sum is
all-reduced: each process gets the same answer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import Tensor
from torch.func import functional_call

from .._checks import as_io
from ..distributed import all_int, all_sum
from ..model import FractionalTSModel
from ..optim import residual_jacobian
from . import simulation
from .objective import FreeRunResidual, Packer
from .recordings import stack_recordings
from .simulation import WindowedResidual, whole_runs, window_starts

__all__ = [
    "CONFIDENCE_Z", "RANK_TOL", "AlphaUncertainty", "alpha_uncertainty", "uncertainty_of",
]

# The normal quantile of the two-sided 95 % interval.
CONFIDENCE_Z = 1.959963984540054
# Directions of the column-scaled ΨᵀΨ whose eigenvalue is below this many machine epsilons per
# parameter of the largest are not determined by the data (two rules' consequents that no
# sample tells apart): ill-conditioned is not undetermined (the robot arm's na = 8, nb = 7 has
# eigenvalues down to 5e-13 of the largest, each one accurate in float64). α's variance is
# computed on the rest, unless α itself leans on them (``UNDETERMINED``).
RANK_TOL = 100.0
# α's squared component along the undetermined directions above which it is reported as not
# determined rather than given a variance that leaves those directions out.
UNDETERMINED = 1e-6

_ALPHA = "model.gl.raw_alpha"


@dataclass(frozen=True)
class AlphaUncertainty:
    """α̂ and its standard error (:mod:`torchfuzzy.identification.uncertainty`).

    Attributes:
        alpha: the model's α.
        se: its standard error, ``None`` where it could not be computed (``reason`` says why).
        ci95: ``(lower, upper)``, α ± 1.96 se within the bounds of α, or ``None``.
        n_rows: the residuals scored (for long recordings: the rows the windows stand for).
        n_parameters: the directions of the parameters that the data determine (rank of Ψ).
        rms: the free run's residual RMS on those rows (σ̂ before the degrees of freedom).
        reason: why ``se`` is ``None``, else ``None``.
        orders, orders_se: with separate orders (``alpha`` and ``se`` are then the output's),
            every order ``(α_y, α_u1, …)`` and its standard error (``None`` where the data do
            not give one: on a bound, not moving the run, not determined); else ``()``.
    """

    alpha: float
    se: float | None
    ci95: tuple[float, float] | None
    n_rows: int
    n_parameters: int
    rms: float | None
    reason: str | None = None
    orders: tuple[float, ...] = ()
    orders_se: tuple[float | None, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["ci95"] = None if self.ci95 is None else list(self.ci95)
        if not self.orders:  # the commensurate order: nothing more to say
            del out["orders"], out["orders_se"]
        else:
            out["orders"], out["orders_se"] = list(self.orders), list(self.orders_se)
        return out


def alpha_uncertainty(
    model: FractionalTSModel, u: Any, y: Any = None, *, learn_alpha: bool = True
) -> AlphaUncertainty:
    """α's standard error and 95 % interval on recorded data (module docstring): on the
    training data, how closely they determined the order the fit found.

    :func:`~torchfuzzy.identify` computes it on its training data
    (``history.alpha_uncertainty``); this gives it for any model and data, in the user's units.

    Args:
        model: a fitted :class:`~torchfuzzy.FractionalTSModel`.
        u: inputs ``(time,)``, ``(time, n_inputs)`` or ``(batch, time, n_inputs)``; or a list
            of ``(u, y)`` recordings (and no ``y``), each run free from its own first
            ``max_lag`` samples.
        y: outputs ``(time,)``, ``(time, 1)`` or ``(batch, time, 1)``.
        learn_alpha: whether α was estimated (``False``: nothing to report, ``se=None``).

    Returns:
        An :class:`AlphaUncertainty` (``se=None`` with the ``reason`` where the data do not
        give one: a free run that diverges, α on a bound or not determined, too few rows).

    Raises:
        NotFittedError: the model has no rules.
        TypeError, ValueError: data that are not signals (NaN, mismatched shapes), another
            number of inputs than the model's, a recording no longer than ``max_lag``.
    """
    model._require_rules()
    lengths = None
    if y is None:
        if isinstance(u, Tensor) or not isinstance(u, Sequence):
            raise TypeError(
                "alpha_uncertainty(model, u, y) needs y; or give a list of (u, y) recordings "
                "as u, without y"
            )
        u_t, y_t, lengths = stack_recordings(u)
    else:
        u_t, y_t = as_io(u, y)
    if u_t.shape[-1] != model.n_inputs:
        raise ValueError(
            f"u must have {model.n_inputs} input channel(s) (the model's n_inputs), got "
            f"{u_t.shape[-1]}"
        )
    shortest = min(lengths) if lengths is not None else u_t.shape[1]
    if shortest <= model.max_lag:
        raise ValueError(
            f"a recording has {shortest} samples: the model runs free after its first "
            f"max_lag = {model.max_lag}, so each needs more"
        )
    like = {"dtype": model.dtype, "device": model.device}
    # the residual runs free_run, which works in the model's deviations from its operating point
    u_t, y_t = model._deviations(u_t.to(**like), y_t.to(**like))
    return uncertainty_of(model, u_t, y_t, lengths, learn_alpha)


def uncertainty_of(
    model: FractionalTSModel,
    u: Tensor,
    y: Tensor,
    lengths: Sequence[int] | None = None,
    learn_alpha: bool = True,
) -> AlphaUncertainty:
    """:func:`alpha_uncertainty` on trusted ``(batch, time, ·)`` tensors of the model's dtype
    and device, in its deviations from its operating point (``lengths``: each experiment's real
    samples, padded at the end), as :func:`~torchfuzzy.identify` calls it on every process of a
    distributed fit."""
    alpha = float(model.output_alpha.detach())
    n_rows = all_int(sum(n - model.max_lag for n in _lengths(y, lengths)), like=y)
    if not learn_alpha:
        return AlphaUncertainty(alpha, None, None, n_rows, 0, None,
                                "α was fixed (learn_alpha=False), not estimated")
    lo, hi = model.gl.alpha_bounds
    # dα/d(raw α) of the scaled sigmoid, for every order (one, or α_y, α_u1, …: the output's
    # first, Ψ's first columns)
    s = torch.sigmoid(model.gl.raw_alpha.detach()).reshape(-1)
    slopes = (hi - lo) * s * (1.0 - s)
    slope, k = float(slopes[0]), slopes.numel()
    info, rss = _information(model, u, y, lengths)
    info, rss = all_sum(info), float(all_sum(rss))
    if not math.isfinite(rss):
        return AlphaUncertainty(alpha, None, None, n_rows, 0, None,
                                "the free run diverges on these data")
    rms = math.sqrt(rss / n_rows)
    if slope == 0.0:
        return AlphaUncertainty(alpha, None, None, n_rows, 0, rms,
                                f"α sits on a bound of {model.gl.alpha_bounds}")
    to_alpha = torch.ones(info.shape[0], dtype=info.dtype, device=info.device)
    # an order on its bound (a zero slope) is no direction, like a parameter that moves nothing
    slopes = slopes.to(info)
    to_alpha[:k] = torch.where(slopes > 0, 1.0 / slopes.clamp(min=1e-300), slopes.new_zeros(()))
    info = info * torch.outer(to_alpha, to_alpha)  # Ψ's α columns in α's own units
    scale = info.diagonal().sqrt()
    moved = scale > 0  # a parameter that moves no residual (one rule's width) is no direction
    if not bool(moved[0]):
        return AlphaUncertainty(alpha, None, None, n_rows, 0, rms,
                                "α does not move the free run on these data")
    keep = moved.nonzero()[:, 0]
    scale = scale[keep]
    scaled = info[keep][:, keep] / torch.outer(scale, scale)  # unit columns: conditioning
    lam, vec = torch.linalg.eigh(scaled)
    determined = lam > RANK_TOL * len(lam) * torch.finfo(lam.dtype).eps * lam[-1]
    rank = int(determined.sum())
    if float(vec[0, ~determined].square().sum()) > UNDETERMINED:
        return AlphaUncertainty(alpha, None, None, n_rows, rank, rms,
                                "α is not determined: it trades against other parameters "
                                "without changing the free run")
    dof = n_rows - rank
    if dof <= 0:
        return AlphaUncertainty(alpha, None, None, n_rows, rank, rms,
                                f"{n_rows} rows do not determine {rank} parameter directions")
    sigma2 = rss / dof

    def se_of(i: int) -> float | None:  # order i's standard error: i is row i of the kept
        if not bool(moved[i]):
            return None
        j = int((keep < i).sum())
        if float(vec[j, ~determined].square().sum()) > UNDETERMINED:
            return None
        var = float((vec[j, determined].square() / lam[determined]).sum()) * sigma2
        return math.sqrt(var) / float(scale[j])

    se = se_of(0)
    assert se is not None  # order 0 moves the run and is determined (checked above)
    half = CONFIDENCE_Z * se
    interval = (max(lo, alpha - half), min(hi, alpha + half))
    if k == 1:
        return AlphaUncertainty(alpha, se, interval, n_rows, rank, rms)
    return AlphaUncertainty(alpha, se, interval, n_rows, rank, rms,
                            orders=tuple(model.alpha.detach().tolist()),
                            orders_se=tuple(se_of(i) for i in range(k)))


def _lengths(y: Tensor, lengths: Sequence[int] | None) -> tuple[int, ...]:
    return tuple(lengths) if lengths is not None else (y.shape[1],) * y.shape[0]


def _names(model: FractionalTSModel) -> list[str]:
    """What a fit estimates, as names in the residual module: α, θ, the widths, the centres
    where they are learnt."""
    names = [_ALPHA, "model.consequent.theta", "model.scheduler.raw_widths"]
    if model.learn_centers:
        names.append("model.scheduler.centers_param")
    return names


def _information(
    model: FractionalTSModel, u: Tensor, y: Tensor, lengths: Sequence[int] | None
) -> tuple[Tensor, Tensor]:
    """``(ΨᵀΨ, Σ e²)`` over this process's experiments' rows from ``max_lag`` on (the raw
    order's column first, in raw units); on long recordings their windows' sums, each scaled
    to the rows it samples."""
    k0 = model.max_lag
    n = _lengths(y, lengths)
    # the simulation stage's thresholds, read at each call (its long-data paths, tested on short
    # data with lowered thresholds, take this one along)
    width, most = simulation.AUTO_WIDTH, simulation.AUTO_MAX_WINDOWS
    if all_int(max(n) - k0, "max", like=y) > simulation.AUTO_MIN_ROWS:  # alike everywhere
        residual: torch.nn.Module = WindowedResidual(model)
        # one width for every window (a recording shorter than it: its whole run), alike on
        # every process
        width = min(width, all_int(min(n) - k0, "min", like=y))
        windows, weights = [], []
        for b, length in enumerate(n):
            starts = window_starts(k0, length, width, most)
            windows += [(b, t) for t in starts]
            # a window's rows stand for its share of the recording's rows
            weights += [(length - k0) / (len(starts) * width)] * len(starts)
        args: tuple = (u, y, windows, width)
        weight = torch.tensor(weights, dtype=y.dtype, device=y.device).repeat_interleave(width)
    else:
        residual = FreeRunResidual(model)
        args = whole_runs(u, y, n, k0)
        weight = None  # padded steps have a zero residual and no sensitivity
    packer = Packer(residual, _names(model))

    def fn(p: Tensor) -> Tensor:
        return functional_call(residual, packer.unflat(p), args).reshape(-1)

    p0 = packer.flat()
    with torch.no_grad():
        e = fn(p0)
    if not bool(torch.isfinite(e).all()):
        return y.new_zeros(p0.numel(), p0.numel()), e.new_tensor(math.inf)
    jac = residual_jacobian(fn, p0).detach()
    if weight is None:
        return jac.T @ jac, e.square().sum()
    return jac.T @ (jac * weight[:, None]), (weight * e.square()).sum()
