"""The guard: what a plant model must never do worse than.

With ``guard=True`` (the default) every stage is judged by the held-out free-run error — the
tail of the training rows simulated after its measured past — and its result is kept only if it
lowers that error; and the returned model is never worse there than the one-rule fractional ARX
at the chosen structure (θ by least squares), which replaces it otherwise. A diverging free run
counts as an infinite error, so the returned model never diverges on its own training data
where the reference does not.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import Tensor

from ..distributed import row_mean
from ..model import FractionalTSModel
from ..simulate import SimulationDivergedError, free_run
from .run import TrainingData

__all__ = ["Guard", "holdout_free_run_cost", "impulse_responses", "local_models_stable"]


# Impulse-response horizon of the local-model stability test, and how much of its tail is read.
STABILITY_HORIZON = 1024
STABILITY_TAIL = 128


@torch.no_grad()
def local_models_stable(model: FractionalTSModel) -> bool:
    """Whether every rule's local model, alone, is a stable fractional linear system.

    Far from every centre the nearest rule takes over (normalised Gaussian memberships), so an
    unstable local model makes the free run explode on an input level the training data never
    reached, even when the held-out tail looks fine. Rule l's output recursion is
    ŷ(k) = Σ_{d≥1} g_l(d) ŷ(k-d) + …, g_l(d) = Σ_i θ_li w_{d-i}(α); its impulse response over
    ``STABILITY_HORIZON`` steps must be finite and must have decayed over the last
    ``STABILITY_TAIL`` steps to at most half its peak.
    """
    na = model.na
    if na == 0:
        return True
    n = STABILITY_HORIZON
    w = model.gl.weights(n, channel=0).to(torch.float64)  # the output's order
    theta = model.consequent.theta.detach().to(torch.float64)[:, :na]  # (rules, na)
    g = w.new_zeros(theta.shape[0], n)
    for i in range(1, na + 1):
        g[:, i:] += theta[:, i - 1 : i] * w[None, : n - i]
    h = impulse_responses(g).abs()
    decayed = h[:, -STABILITY_TAIL:].amax(-1) <= 0.5 * h.amax(-1)
    return bool((torch.isfinite(h).all(-1) & decayed).all())


def impulse_responses(g: Tensor) -> Tensor:
    """h(0) = 1, h(k) = Σ_{d=1..k} g(d) h(k-d) for k < n, of each row of ``g`` ``(rows, n)``
    (``g[:, 0]`` is not read): the power series 1 / (1 - G(z)) to n terms.

    Newton's iteration h ← h (2 - (1 - G) h), each step doubling the terms that are exact, on
    FFT products: O(n log n) per rule and every rule at once, where the (n × n) triangular
    solve of each rule cost O(n²) (7 ms a call on the fractional NARX, a fifth of its fit,
    where the rule search tests every candidate rule base). An FFT product's rounding is
    relative to its largest terms, so a row whose response exceeds ``SERIES_LIMIT`` (or
    overflows) is solved again by forward substitution, exact to rounding at every term (on
    the DaISy recordings and the known-truth suite: at most 4 % of the rules tested)."""
    rows, n = g.shape
    a = -g
    a[:, 0] = 1.0
    h = g.new_ones(rows, 1)
    m = 1
    while m < n:
        m = min(2 * m, n)
        e = -_product(a[:, :m], h, m)
        e[:, 0] += 2.0
        h = _product(h, e, m)
    peak = h.abs().amax(-1)
    redo = ~torch.isfinite(peak) | (peak > SERIES_LIMIT)
    for r in redo.nonzero()[:, 0].tolist():
        # row k of the unit lower-triangular system: -g(k - j) for j < k, a strided window of
        # -g behind n - 1 zeros (g(0) on the diagonal is not read)
        lower = torch.cat([g.new_zeros(n - 1), -g[r]]).unfold(0, n, 1).flip(-1)
        delta = g.new_zeros(n, 1)
        delta[0] = 1.0
        h[r] = torch.linalg.solve_triangular(lower, delta, upper=False, unitriangular=True)[:, 0]
    return h


# Above this peak an impulse response is solved term by term (impulse_responses): the FFT
# products' rounding, eps times the product of the largest terms, stays below 1e-7 of the peak.
SERIES_LIMIT = 1e6


def _product(x: Tensor, y: Tensor, m: int) -> Tensor:
    """The first ``m`` terms of the power-series product of the rows of ``x`` and ``y``."""
    size = 1 << (x.shape[-1] + y.shape[-1] - 2).bit_length()
    return torch.fft.irfft(torch.fft.rfft(x, size) * torch.fft.rfft(y, size), size)[..., :m]


@torch.no_grad()
def holdout_free_run_cost(
    model: FractionalTSModel, data: TrainingData, stable_rules: bool = True
) -> float:
    """MSE of the free run over the held-out rows after their measured past (``inf`` if it
    diverges, or if a local model of several rules is unstable). ``data`` is in the model's
    internal coordinates (deviations)."""
    if stable_rules and model.n_rules > 1 and not local_models_stable(model):
        return math.inf

    def simulate(u: Tensor, y_w: Tensor, u_w: Tensor) -> Tensor:
        return free_run(model, u, y_init=y_w, u_init=u_w)

    try:
        cost = float(data.held_out_free_run(simulate))
    except SimulationDivergedError:
        return math.inf
    return cost if math.isfinite(cost) else math.inf


def one_rule_reference(
    model: FractionalTSModel, data: TrainingData, ridge: float
) -> FractionalTSModel:
    """The one-rule fractional ARX of ``model``'s structure and current α, θ by least squares on
    the fitted rows (what the structure search scored). It keeps ``model``'s statistics and
    output range; with one rule every membership is 1, so they do not enter θ."""
    ref = copy.deepcopy(model)
    u, y = data.u, data.y
    t0 = max(data.starts)  # the data up to the last fitted row, and the fitted rows in it
    fit = data.fit[:, : t0 - model.max_lag]
    z = ref.antecedent_samples(u[:, :t0], y[:, :t0])[fit]
    ref.set_rules(row_mean(z)[None], z.new_ones(1))
    ref.fit_consequents(u[:, :t0], y[:, :t0], ridge=ridge, rows=fit)
    return ref


class Guard:
    """Keeps each stage only if it lowers the held-out free-run cost, and the final model only
    if it beats the one-rule reference. Its :meth:`report` goes into ``FitHistory.guard``."""

    def __init__(
        self,
        model: FractionalTSModel,
        data: TrainingData,
        ridge: float,
        state: dict | None = None,
        *,
        stable_rules: bool = True,
    ) -> None:
        self.data = data
        self.stable_rules = stable_rules
        self.reference = one_rule_reference(model, data, ridge)
        self.kept = "model"
        if state is None:
            self.reference_cost = holdout_free_run_cost(self.reference, data)
            self.costs: dict[str, float] = {"start": self._cost_of(model)}
            self.reverted: list[str] = []
            self._snapshot: dict | None = None
            self._cost = math.inf
            return
        # Resumed: the reference and the pre-stage snapshot are the interrupted fit's own (the
        # reference has one order even where the model's were split after it was made).
        if self.reference.separate_orders and state["reference"]["gl.raw_alpha"].ndim == 0:
            self.reference.join_orders()
        self.reference.load_state_dict(state["reference"])
        self.reference_cost = float(state["reference_cost"])
        self.costs = {k: float(v) for k, v in state["costs"].items()}
        self.reverted = list(state["reverted"])
        self._snapshot = state["snapshot"]
        self._cost = float(state["cost"])

    def _cost_of(self, model: FractionalTSModel) -> float:
        return holdout_free_run_cost(model, self.data, self.stable_rules)

    def state(self) -> dict:
        """What a checkpoint needs to resume the guard exactly."""
        return {
            "reference": self.reference.state_dict(),
            "reference_cost": self.reference_cost,
            "costs": dict(self.costs),
            "reverted": list(self.reverted),
            "snapshot": self._snapshot,
            "cost": self._cost,
        }

    @property
    def _current(self) -> float:
        # Nothing changes the model between stages, so the cost last recorded (at the start or
        # after the previous stage) is the model's cost now: no second free run.
        return list(self.costs.values())[-1]

    def before(self, model: FractionalTSModel) -> None:
        self._snapshot = copy.deepcopy(model.state_dict())
        self._cost = self._current

    def after(self, name: str, model: FractionalTSModel) -> None:
        cost = self._cost_of(model)
        if not cost <= self._cost:
            model.load_state_dict(self._snapshot)
            self.reverted.append(name)
            cost = self._cost
        self.costs[name] = cost

    def final(self, model: FractionalTSModel) -> FractionalTSModel:
        """``model``, or the one-rule reference where the model is not better than it."""
        if self._current <= self.reference_cost:
            return model
        self.kept = "one_rule_reference"
        return self.reference

    def report(self) -> dict:
        def plain(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {
            "holdout_free_run_mse": {k: plain(v) for k, v in self.costs.items()},
            "reference_mse": plain(self.reference_cost),
            "reverted": self.reverted,
            "kept": self.kept,
        }
