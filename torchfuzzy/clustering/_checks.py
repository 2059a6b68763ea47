"""Input checks of the clustering functions and estimators: samples, their spread, initial
centres and the FCM exponent.

The generic int / real / option checks live in :mod:`torchfuzzy._checks` (one policy: ``TypeError``
for a wrong type, ``ValueError`` for a bad value); these are the ones that know about samples and
centres. Each public function calls them once, at the door; the kernels trust their input.

Shape:
    - ``Z``: ``(N, d)`` samples, one row per time step.
    - ``init`` (initial centres): ``(c, d)``, with the ``d`` of ``Z``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from .._checks import check_real
from ..distributed import all_int


def _check_samples(Z: Any, name: str = "Z", *, min_rows: int = 1) -> Tensor:
    if not isinstance(Z, Tensor):
        raise TypeError(
            f"{name} must be a torch.Tensor of shape (N, d); got {type(Z).__name__}. "
            "Convert it with torch.as_tensor(x, dtype=torch.float64)."
        )
    if not Z.dtype.is_floating_point:
        raise TypeError(
            f"{name} must have a floating-point dtype (float32 or float64); got {Z.dtype}. "
            f"Convert it with {name}.double() or {name}.float()."
        )
    if Z.ndim != 2:
        raise ValueError(
            f"{name} must be 2-D with shape (N, d), one row per sample; got {Z.ndim}-D with "
            f"shape {tuple(Z.shape)}. Reshape it, e.g. {name}.reshape(-1, d)."
        )
    if Z.shape[1] < 1:
        raise ValueError(
            f"{name} must have at least one feature column; got shape {tuple(Z.shape)}."
        )
    if Z.shape[0] < min_rows:
        raise ValueError(
            f"{name} must have at least {min_rows} samples (rows); got N={Z.shape[0]}. "
            "Pass more samples or ask for fewer clusters."
        )
    finite = torch.isfinite(Z)
    if not bool(finite.all()):
        bad = (~finite).nonzero()
        r, col = (int(v) for v in bad[0])
        raise ValueError(
            f"{name} must be finite; found {bad.shape[0]} NaN/Inf entries, the first at row {r}, "
            f"column {col} (value {Z[r, col].item()}). Remove or impute those samples first."
        )
    return Z


def _check_spread(Z: Tensor, name: str = "Z") -> None:
    # A constant column carries no clustering information and usually means standardisation
    # divided by zero upstream, or that a regressor is identically zero.
    spread = Z.amax(0) - Z.amin(0)
    const = (spread == 0).nonzero().flatten().tolist()
    if const:
        raise ValueError(
            f"{name} has constant feature column(s) {const} (zero spread); they cannot be "
            "clustered or standardised. Drop them from the antecedent."
        )


def _check_fit_samples(Z: Any) -> Tensor:
    """What every clustering estimator's ``fit`` needs: at least two finite samples, no constant
    feature column."""
    Z = _check_samples(Z, min_rows=2)
    _check_spread(Z)
    return Z


def _check_init(init: Any, Z: Tensor, *, at_most_n: bool = True) -> Tensor:
    if not isinstance(init, Tensor):
        raise TypeError(
            f"init must be a torch.Tensor of initial centres with shape (c, d={Z.shape[1]}); got "
            f"{type(init).__name__}."
        )
    if not init.dtype.is_floating_point:
        raise TypeError(f"init must have a floating-point dtype; got {init.dtype}.")
    if init.ndim != 2 or init.shape[1] != Z.shape[1]:
        raise ValueError(
            f"init must have shape (c, d) with d={Z.shape[1]} matching Z; got shape "
            f"{tuple(init.shape)}."
        )
    c = init.shape[0]
    if c < 1:
        raise ValueError("init must hold at least one centre (c >= 1); got c=0.")
    n = all_int(Z.shape[0], like=Z)  # every process's samples in a sharded fit
    if at_most_n and c > n:
        raise ValueError(f"init has c={c} centres but Z has only N={n} samples; use c <= N.")
    if not bool(torch.isfinite(init).all()):
        raise ValueError("init must be finite; it contains NaN or Inf.")
    return init.to(dtype=Z.dtype, device=Z.device)


def _check_m(m: Any) -> float:
    return check_real(
        m,
        "m",
        low=1.0,
        low_open=True,
        hint=" m is the FCM weighting exponent; m <= 1 is not fuzzy (the paper uses m = 2).",
    )
