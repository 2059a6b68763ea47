"""The satisfactory FCM: weighted farthest-point candidate centres (Table 1, step 2; SPEC §3
step 1), and :class:`SatisfactoryFCM`, which runs FCM from them.

The candidate count is the satisfactory FCM's choice of the number of clusters; SKFCM starts its
growth from it.

Shape:
    - ``Z``: ``(N, d)`` samples; candidate ``centers``: ``(c, d)``, rows of ``Z``; ``indices``,
      ``weights``, ``max_distances``: ``(c,)``.
    - :class:`SatisfactoryFCM` after ``fit``: ``cluster_centers_`` ``(c, d)``, ``membership_``
      ``(N, c)``, ``widths_`` ``(c,)``.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import torch
from torch import Tensor

from .._checks import check_int, check_real
from ._checks import _check_fit_samples, _check_m
from ._kernels import MAX_SAMPLES, _centred, _collapse, _data_scale, _subsample
from .fcm import fcm, fuzzy_widths

__all__ = ["CandidateResult", "SatisfactoryFCM", "satisfactory_candidates"]


class CandidateResult(NamedTuple):
    """Result of :func:`satisfactory_candidates`.

    Attributes:
        centers: ``(c, d)`` candidate centres, rows of ``Z``, in the order they were added.
        indices: ``(c,)`` int64 row indices of the centres in ``Z``.
        weights: ``(c,)`` weights ``w_i = alpha_w**(i-1)``.
        max_distances: ``(c,)`` float64; entry ``k`` is ``max_j min_{i<=k} w_i‖z_j - c_i‖`` with
            the first ``k + 1`` centres. The last entry is ``< delta`` unless the cap was hit.
        reached_delta: whether the search stopped on ``delta`` (``False``: on ``max_centers``).
    """

    centers: Tensor
    indices: Tensor
    weights: Tensor
    max_distances: Tensor
    reached_delta: bool


def satisfactory_candidates(
    Z: Tensor,
    *,
    delta: float,
    alpha_w: float = 0.5,
    max_centers: int = 100,
    max_samples: int | None = MAX_SAMPLES,
) -> CandidateResult:
    """Candidate centres of the satisfactory FCM (Table 1, step 2; SPEC §3 step 1).

    The first centre is the sample nearest the mean of ``Z`` (lowest index on ties); the second
    is the sample farthest from the first — which is what the weighted rule below picks with one
    centre. Weights are ``w_1 = 1, w_2 = α_w, w_{c+1} = w_c · α_w``. Then repeat:
    ``d_j = min_i w_i ‖z_j − c_i‖``; stop if ``max_j d_j < delta``, else add the sample
    ``argmax_j d_j``. The search always returns at least 2 centres; it stops at ``max_centers``
    with a warning. Because ``w_c → 0`` the loop ends for any ``delta > 0``. Duplicate samples
    are fine: a copy of a centre has ``d_j = 0`` and is never picked. With more than
    ``max_samples`` samples the search runs on every s-th one (s the smallest stride that
    leaves at most ``max_samples``; deterministic), and the distances refer to those.

    Args:
        Z: samples (standardised, so that ``delta`` is in units of standard deviations).
        delta: stopping threshold on the largest weighted distance, > 0 (absolute).
        alpha_w: weight decay factor, in (0, 1).
        max_centers: cap on the number of centres, >= 2.
        max_samples: search a stride subsample above this many samples (``None``: never).

    Returns:
        :class:`CandidateResult`.

    Shape:
        ``Z``: ``(N, d)``; ``centers``: ``(c, d)``.

    Raises:
        TypeError, ValueError: bad ``Z`` (also N < 2 or a constant column), ``delta <= 0``,
            ``alpha_w`` outside (0, 1), ``max_centers < 2``.
    """
    Z = _check_fit_samples(Z)
    delta = check_real(delta, "delta", low=0.0, low_open=True)
    alpha_w = check_real(
        alpha_w,
        "alpha_w",
        low=0.0,
        high=1.0,
        low_open=True,
        hint=" alpha_w is the weight decay of new centres (Table 1: alpha_w < 1).",
    )
    max_centers = check_int(max_centers, "max_centers", 2)
    max_samples = check_int(max_samples, "max_samples", 2, allow_none=True)
    Z, stride = _subsample(Z, max_samples)
    max_centers = min(max_centers, Z.shape[0])

    Zc, z_sq, _ = _centred(Z)
    first = int(z_sq.argmin())

    def dist_to(k: int) -> Tensor:
        return (Zc - Zc[k]).square_().sum(1).sqrt_()

    indices = [first]
    weights = [1.0]
    dmin = dist_to(first)  # running min_i w_i ‖z_j − c_i‖
    max_d: list[float] = []
    reached = False
    while True:
        val, k = dmin.max(0)
        max_d.append(float(val))
        if len(indices) >= 2 and max_d[-1] < delta:
            reached = True
            break
        if len(indices) >= max_centers:
            break
        w = weights[-1] * alpha_w if len(indices) > 1 else alpha_w
        indices.append(int(k))
        weights.append(w)
        dmin = torch.minimum(dmin, w * dist_to(int(k)))
    if not reached:
        warnings.warn(
            f"satisfactory_candidates stopped at max_centers={max_centers} with max weighted "
            f"distance {max_d[-1]:.4g} >= delta={delta}; raise delta or lower alpha_w.",
            stacklevel=2,
        )
    idx = torch.tensor(indices, dtype=torch.int64, device=Z.device)
    return CandidateResult(
        Z[idx].clone(),
        idx * stride,  # rows of the whole Z
        torch.tensor(weights, dtype=Z.dtype, device=Z.device),
        torch.tensor(max_d, dtype=torch.float64),
        reached,
    )


class SatisfactoryFCM:
    """Plain satisfactory FCM: weighted farthest-point candidates, then FCM from them.

    The rule count is the number of candidates found by :func:`satisfactory_candidates`; FCM
    starts from the candidate centres (so no random membership). Compare with :class:`SKFCM`.

    Args:
        delta: candidate-search threshold (absolute, in the units of ``Z``), > 0.
        alpha_w: weight decay of new candidates, in (0, 1).
        m: FCM weighting exponent, > 1.
        tol: FCM relative tolerance on H (see :func:`fcm`).
        max_iter: FCM iteration cap.
        max_clusters: cap on the number of candidates.
        collapse_tol: two centres closer than ``collapse_tol`` × (RMS radius of Z) count as
            collapsed; reported in ``collapse_``.

    Attributes (after ``fit``):
        cluster_centers_ ``(c, d)``, membership_ ``(N, c)``, n_clusters_, objective_ (FCM
        history of H), n_iter_, widths_ ``(c,)`` (see :func:`fuzzy_widths`), candidates_
        (:class:`CandidateResult`), collapse_ (``None`` or a dict with ``pairs``,
        ``min_distance``, ``threshold``).
    """

    def __init__(
        self,
        delta: float = 1.0,
        alpha_w: float = 0.5,
        *,
        m: float = 2.0,
        tol: float = 1e-6,
        max_iter: int = 300,
        max_clusters: int = 30,
        collapse_tol: float = 1e-2,
    ) -> None:
        self.delta = delta
        self.alpha_w = alpha_w
        self.m = m
        self.tol = tol
        self.max_iter = max_iter
        self.max_clusters = max_clusters
        self.collapse_tol = collapse_tol

    def fit(self, Z: Tensor) -> SatisfactoryFCM:
        """Find the candidates and run FCM from them.

        Args:
            Z: standardised antecedent samples ``(N, d)``.

        Returns:
            self.

        Raises:
            TypeError, ValueError: bad input or settings.
        """
        Z = _check_fit_samples(Z)
        m = _check_m(self.m)
        collapse_tol = check_real(self.collapse_tol, "collapse_tol", low=0.0)
        cand = satisfactory_candidates(
            Z, delta=self.delta, alpha_w=self.alpha_w, max_centers=self.max_clusters
        )
        res = fcm(Z, cand.centers, m=m, tol=self.tol, max_iter=self.max_iter)
        self.candidates_ = cand
        self.cluster_centers_ = res.centers
        self.membership_ = res.membership
        self.n_clusters_ = res.centers.shape[0]
        self.objective_ = res.objective
        self.n_iter_ = res.n_iter
        self.widths_ = fuzzy_widths(Z, res.centers, res.membership, m)
        self.collapse_ = _collapse(res.centers, collapse_tol * _data_scale(Z))
        return self
