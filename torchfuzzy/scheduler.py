"""Gaussian scheduling (membership) functions of the Takagi–Sugeno rule base (paper eq 10).

    μ_l(z) = exp(-‖z - c_l‖² / s_l²),      μ̄_l = μ_l / Σ_j μ_j

with one centre c_l per rule and one width s_l > 0 per rule (the paper) or, as an option, one per
rule and dimension: μ_l(z) = exp(-Σ_d (z_d - c_ld)² / s_ld²).

The normalisation is done on log μ_l with a softmax, so a sample far from every centre, whose
μ_l all underflow to 0 in floating point, still gets finite memberships that sum to 1 (the nearest
rule, measured in widths, takes it). Widths are stored as log-widths (``raw_widths``, mapped by
:class:`~torchfuzzy.constraints.Positive`), the coordinates on which the identification takes its
Levenberg–Marquardt steps.

Eq 10 is also written out as a quadratic in the raw (unstandardised) regressor,
:func:`_log_memberships_quadratic`, for the free run (:mod:`torchfuzzy.simulate`), which folds
the memberships of the output lags it feeds back into one matmul per step; the two forms are
tested against each other.

Shape:
    z: ``(batch, time, n_features)`` → memberships ``(batch, time, n_rules)``.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ._checks import as_tensor, check_finite, check_floating, check_int
from .constraints import Positive

__all__ = ["GaussianScheduler"]


class GaussianScheduler(nn.Module):
    """Normalised Gaussian memberships of ``n_rules`` rules over ``n_features`` antecedents.

    Args:
        n_rules: number of rules n (>= 1).
        n_features: antecedent dimension d (>= 1).
        per_dimension_width: one width per rule and dimension instead of one per rule.
        learn_centers: whether the centres receive gradients (the paper fixes them by clustering).
        learn_widths: whether the widths receive gradients.

    Attributes:
        centers: ``(n_rules, n_features)``, settable.
        widths: ``(n_rules,)`` or ``(n_rules, n_features)``, positive, settable.
        raw_widths: the ``nn.Parameter`` behind ``widths`` (log-widths).

    Shape:
        Input ``(batch, time, n_features)``, output ``(batch, time, n_rules)``.

    Initial state: centres at 0 and unit widths, until set (typically from SKFCM).
    """

    def __init__(
        self,
        n_rules: int,
        n_features: int,
        *,
        per_dimension_width: bool = False,
        learn_centers: bool = False,
        learn_widths: bool = True,
    ) -> None:
        super().__init__()
        check_int(n_rules, "n_rules", 1)
        check_int(n_features, "n_features", 1)
        self.n_rules = n_rules
        self.n_features = n_features
        self.per_dimension_width = bool(per_dimension_width)
        self.width_constraint = Positive()
        width_shape = (n_rules, n_features) if per_dimension_width else (n_rules,)
        # Parameters in both cases (requires_grad toggles learning), so state_dict keys do not
        # depend on what is being learnt.
        self.centers_param = nn.Parameter(
            torch.zeros(n_rules, n_features, dtype=torch.float64), requires_grad=learn_centers
        )
        self.raw_widths = nn.Parameter(
            torch.zeros(width_shape, dtype=torch.float64), requires_grad=learn_widths
        )

    # -- constrained parameters -------------------------------------------------------------
    @property
    def centers(self) -> Tensor:
        return self.centers_param

    @centers.setter
    def centers(self, value: Tensor) -> None:
        value = self._checked(value, "centers", (self.n_rules, self.n_features))
        with torch.no_grad():
            self.centers_param.copy_(value)

    @property
    def widths(self) -> Tensor:
        return self.width_constraint.transform(self.raw_widths)

    @widths.setter
    def widths(self, value: Tensor) -> None:
        value = self._checked(value, "widths", tuple(self.raw_widths.shape), allow_scalar=True)
        raw = self.width_constraint.inverse_transform(value)
        with torch.no_grad():
            self.raw_widths.copy_(raw.expand_as(self.raw_widths))

    def _checked(
        self, value: object, name: str, shape: tuple[int, ...], *, allow_scalar: bool = False
    ) -> Tensor:
        t = as_tensor(value, name)
        check_floating(t, name)
        check_finite(t, name)
        if tuple(t.shape) != shape and not (allow_scalar and t.ndim == 0):
            raise ValueError(f"{name} must have shape {shape}, got {tuple(t.shape)}")
        return t.to(dtype=self.raw_widths.dtype, device=self.raw_widths.device)

    # -- evaluation ---------------------------------------------------------------------------
    def log_memberships(self, z: Tensor) -> Tensor:
        """Unnormalised log-memberships log μ_l(z) = -‖z - c_l‖² / s_l² (eq 10), for diagnostics.

        Args:
            z: antecedent vectors.

        Returns:
            Tensor ``(batch, time, n_rules)``; very negative entries mean "far from rule l".

        Raises:
            ValueError: ``z``'s last dimension is not ``n_features``.
        """
        if z.shape[-1] != self.n_features:
            raise ValueError(
                f"z must have {self.n_features} features in its last dimension, got shape "
                f"{tuple(z.shape)}"
            )
        return _log_memberships(z, self.centers.to(z.dtype), self.widths.to(z.dtype))

    def forward(self, z: Tensor) -> Tensor:
        """Normalised memberships μ̄_l(z), summing to 1 over rules (eqs 10–11).

        Args:
            z: antecedent vectors ``(batch, time, n_features)``.

        Returns:
            Tensor ``(batch, time, n_rules)``, finite, rows summing to 1.
        """
        if z.shape[-1] != self.n_features:
            raise ValueError(
                f"z must have {self.n_features} features in its last dimension, got shape "
                f"{tuple(z.shape)}"
            )
        # softmax(-d²) computed as softmax(-(d² - d²_min)) with the distances measured in units of
        # each sample's largest scaled coordinate a: q = d²/a² never overflows, the nearest rule's
        # logit is exactly 0, and only the far rules' logits may round to -inf (|z| ≳ 1e19 in
        # float32 would otherwise make every logit -inf and the softmax NaN). No branch, so
        # torch.func and torch.export trace it.
        scaled = (z[..., None, :] - self.centers.to(z.dtype)) / self._dimension_widths(z.dtype)
        a = scaled.detach().abs().amax(dim=(-1, -2), keepdim=True)
        a = a.clamp_min(torch.finfo(z.dtype).tiny)
        q = ((scaled / a) ** 2).sum(-1)
        excess = q - q.min(dim=-1, keepdim=True).values
        a2 = (a * a)[..., 0]
        logits = -torch.where(excess > 0, excess * a2, torch.zeros_like(excess))
        return torch.softmax(logits, dim=-1)

    def _dimension_widths(self, dtype: torch.dtype) -> Tensor:
        widths = self.widths.to(dtype)
        return widths if widths.ndim == 2 else widths[:, None]

    def extra_repr(self) -> str:
        return (
            f"n_rules={self.n_rules}, n_features={self.n_features}, "
            f"per_dimension_width={self.per_dimension_width}"
        )


# Eq 10 twice, unchecked, for inner loops: the difference form below, and the quadratic form
# that the free run (torchfuzzy.simulate) needs for the output lags it feeds back.
def _log_memberships(z: Tensor, centers: Tensor, widths: Tensor) -> Tensor:
    """log μ_l(z) = -Σ_d (z_d - c_ld)² / s_ld², ``(..., n_rules)``; ``widths`` ``(n_rules,)`` or
    ``(n_rules, d)``."""
    # Difference form (not ‖z‖² - 2 z·c + ‖c‖²): no cancellation near a centre.
    diff = z[..., None, :] - centers  # (..., n_rules, d)
    if widths.ndim == 1:
        return -(diff * diff).sum(-1) / (widths * widths)
    scaled = diff / widths
    return -(scaled * scaled).sum(-1)


def _log_memberships_quadratic(
    centers: Tensor, widths: Tensor, mean: Tensor, std: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Eq 10 as a quadratic in raw (unstandardised) units x, where z = (x - mean) / std:

        log μ_l(x) = Σ_d q_ld x_d² + Σ_d b_ld x_d + c_l,
        P = 1 / (std² s²),  c' = mean + std · c,  q = -P,  b = 2 P c',  c_l = -Σ_d P_ld c'_ld²

    Linear in the features (x_d², x_d), so a caller can fold it into a matmul; it cancels where
    x is near a centre, so prefer :func:`_log_memberships` where x is known up front.

    Args:
        centers: ``(n_rules, d)``, standardised units.
        widths: ``(n_rules,)`` or ``(n_rules, d)``.
        mean, std: ``(d,)``, the standardisation of the d antecedent columns.

    Returns:
        ``(q, b, c)`` of shapes ``(n_rules, d)``, ``(n_rules, d)``, ``(n_rules,)``.
    """
    widths = widths if widths.ndim == 2 else widths[:, None]
    precision = 1.0 / (std * widths) ** 2
    centres_raw = mean + std * centers
    quad = -precision
    lin = 2.0 * precision * centres_raw
    return quad, lin, -(precision * centres_raw * centres_raw).sum(-1)
