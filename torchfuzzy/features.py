"""Static input features before the fractional difference: Δ^α g_j(u), not only Δ^α u.

The paper's regressor holds Δ^α u(k - j), so no static nonlinearity can sit *inside* the
fractional dynamics — yet that is the commonest nonlinear plant (fractional Hammerstein: a
valve, a saturation, the u² heating power of a resistor), and the academic example itself
contains Δ^α[u²]. :class:`InputFeatures` maps each input to a small basis g_1(u) … g_p(u) whose
fractional differences then enter φ like inputs of their own; the consequents stay linear in θ,
so the least-squares steps (eq 20, variable projection) apply unchanged.

Bases (``BASES``), per input u in deviations from the operating point, r = max |u| on the
training data:

- ``"poly"``: u, u²/r, …, u^d/r^(d-1) — powers scaled by r so that every feature keeps u's units
  and size (the LS problem stays conditioned whatever the units);
- ``"partition"``: u·μ_1(u), …, u·μ_s(u) with μ_i normalised Gaussian memberships evenly spread
  over the training range: a gain that varies smoothly with the level, zero at the operating
  point like every deviation.

The training range is stored in buffers (:meth:`InputFeatures.fit`), so ``simulate``, save/load
and export carry the basis with the model. Beyond that range the partition is held at its edge
value (u is clipped to the range first): its sets interpolate gains between levels the data
visited, and say nothing past the outer ones, where the edge gain would extrapolate a
saturation linearly (a known-truth saturating Hammerstein whose test input reached −4.0 against
a training minimum of −2.0 scored 5.7 % with the edge gain and 75.0 % held at the edge:
``scripts/bench_accuracy.py``'s ``hammerstein_sat_a0.8_noise_s1``). The polynomial is a global
form and extrapolates as itself: a true u² keeps growing beyond the range (held at the edge, the
academic example's seed 1 fell from 57.1 % to 51.7 %).

Shape:
    u ``(batch, time, n_inputs)`` → ``(batch, time, n_features)``, the features of input 1
    first, then those of input 2, ….
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from ._checks import check_int, check_option
from .distributed import all_max, all_min, all_sum

__all__ = ["BASES", "InputFeatures"]

BASES = ("poly", "partition")

# A partition set must carry at least this many samples' worth of membership: finer sets are
# fitted on a handful of points and extrapolate wildly in free run.
MIN_SET_MASS = 10.0


class InputFeatures(nn.Module):
    """A static basis g(u) per input, applied before Δ^α (fractional Hammerstein features).

    Args:
        n_inputs: number of inputs m.
        basis: ``"poly"`` or ``"partition"`` (module docstring).
        degree: highest power of ``"poly"`` (1 is the plain input).
        sets: number of ``"partition"`` sets (at least 2).

    Attributes:
        low, high: buffers ``(n_inputs,)``, the training range of each input in deviations
            (NaN until :meth:`fit`).
    """

    def __init__(self, n_inputs: int, basis: str = "poly", *, degree: int = 3, sets: int = 3):
        super().__init__()
        self.n_inputs = check_int(n_inputs, "n_inputs", 1)
        self.basis = check_option(basis, BASES, "basis")
        self.degree = check_int(degree, "degree", 1)
        self.sets = check_int(sets, "sets", 2)
        self.register_buffer("low", torch.full((self.n_inputs,), math.nan, dtype=torch.float64))
        self.register_buffer("high", torch.full((self.n_inputs,), math.nan, dtype=torch.float64))

    @property
    def per_input(self) -> int:
        """Features per input."""
        return self.degree if self.basis == "poly" else self.sets

    @property
    def n_features(self) -> int:
        return self.n_inputs * self.per_input

    def settings(self) -> dict:
        return {"basis": self.basis, "degree": self.degree, "sets": self.sets}

    def names(self, inputs: list[str]) -> list[str]:
        """Labels of the features, e.g. ``["u", "u^2", "u^3"]`` or ``["u·μ1", "u·μ2"]``."""
        if self.basis == "poly":
            return [n if p == 1 else f"{n}^{p}" for n in inputs for p in range(1, self.degree + 1)]
        return [f"{n}·μ{i}" for n in inputs for i in range(1, self.sets + 1)]

    @torch.no_grad()
    def fit(self, u: Tensor) -> InputFeatures:
        """Store each input's training range (``u`` in deviations, ``(batch, time, n_inputs)``).

        Raises:
            ValueError: an input that does not vary on the training data, or a partition
                finer than the data allow (a set with fewer than ``MIN_SET_MASS`` samples).
        """
        flat = u.reshape(-1, self.n_inputs)
        low, high = all_min(flat.amin(0)), all_max(flat.amax(0))  # over every process's data
        scale = torch.maximum(low.abs(), high.abs())
        tiny = (high - low) <= 1e-12 * scale.clamp_min(torch.finfo(u.dtype).tiny)
        if bool(tiny.any()):
            j = int(tiny.nonzero()[0, 0]) + 1
            raise ValueError(
                f"input {j} is constant on the training data: a feature basis of it has "
                "nothing to fit; use input_features='none' or excite that input"
            )
        self.low.copy_(low.to(self.low))
        self.high.copy_(high.to(self.high))
        if self.basis == "partition":
            mass = all_sum(self._memberships(flat[None]).sum(1)[0])  # (n_inputs, sets)
            if bool((mass < MIN_SET_MASS).any()):
                j, i = (int(v) + 1 for v in (mass < MIN_SET_MASS).nonzero()[0])
                raise ValueError(
                    f"feature_sets={self.sets} is finer than the data allow: set {i} of input "
                    f"{j} covers {float(mass[j - 1, i - 1]):.1f} samples (at least "
                    f"{MIN_SET_MASS:g} needed); use fewer sets or more data"
                )
        return self

    def _memberships(self, u: Tensor) -> Tensor:
        """Normalised Gaussian memberships ``(batch, time, n_inputs, sets)``."""
        low, high = self.low.to(u.dtype), self.high.to(u.dtype)
        t = torch.linspace(0.0, 1.0, self.sets, dtype=u.dtype, device=u.device)
        centres = low[:, None] + (high - low)[:, None] * t  # (n_inputs, sets)
        width = (high - low) / (self.sets - 1)  # neighbours cross at exp(-1/8) ≈ 0.88
        logits = -0.5 * ((u[..., None] - centres) / width[:, None]).square()
        return torch.softmax(logits, dim=-1)

    def forward(self, u: Tensor) -> Tensor:
        # No fitted-check here: a host sync per call, and torch.export cannot trace it. The
        # model fits the range in fit_standardization; unfitted features give NaN.
        if self.basis == "poly":
            r = torch.maximum(self.low.abs(), self.high.abs()).to(u.dtype)
            s = u / r
            powers = [u * s ** (p - 1) for p in range(1, self.degree + 1)]
            out = torch.stack(powers, dim=-1)  # (batch, time, n_inputs, degree)
        else:  # held at the edge beyond the training range (module docstring)
            u = torch.minimum(torch.maximum(u, self.low.to(u.dtype)), self.high.to(u.dtype))
            out = u[..., None] * self._memberships(u)
        return out.reshape(*u.shape[:-1], self.n_features)

    def extra_repr(self) -> str:
        what = f"degree={self.degree}" if self.basis == "poly" else f"sets={self.sets}"
        return f"n_inputs={self.n_inputs}, basis={self.basis!r}, {what}"
