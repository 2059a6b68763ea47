"""Clustering of the antecedent samples: K-means, fuzzy C-means and SKFCM (paper section 3.1).

The scheduler of the fuzzy multi-model needs one centre ``c_l`` and one width ``s_l`` per rule,
and the number of rules. This module finds them from the antecedent samples ``Z``:

- :func:`kmeans` — Lloyd's algorithm from given centres (eqs 14–15).
- :func:`fcm` — fuzzy C-means (eqs 16–18), from given centres or from a random membership matrix
  (the classic FCM the paper criticises).
- :func:`satisfactory_candidates` — the weighted farthest-point candidate search of the
  satisfactory FCM (Table 1, step 2).
- :class:`SatisfactoryFCM` — candidates, then FCM.
- :class:`SKFCM` — candidates, K-means refinement, FCM, and growth of the rule count (Table 1,
  steps 2–3; SPEC §3).

Everything runs in torch, vectorised over samples, in the dtype and on the device of ``Z``, with
O(N·c) memory (no N×N matrix). Nothing is random unless ``fcm`` is asked for a random initial
membership through ``random_state``.

Shape:
    - ``Z``: ``(N, d)`` antecedent samples, one row per time step (the estimators expect them
      standardised, e.g. with training statistics).
    - centres: ``(c, d)``; memberships: ``(N, c)`` with rows summing to 1; widths: ``(c,)``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch
from torch import Tensor

from ._checks import check_int, check_option, check_real

__all__ = [
    "CRITERIA",
    "EMPTY_CLUSTER_STRATEGIES",
    "SKFCM",
    "CandidateResult",
    "FCMResult",
    "KMeansResult",
    "SatisfactoryFCM",
    "fcm",
    "fcm_membership",
    "fuzzy_widths",
    "kmeans",
    "satisfactory_candidates",
]

ScoreFn = Callable[[Tensor, Tensor], float]

#: Ways to choose the number of rules in :class:`SKFCM` (SPEC §3 step 4).
CRITERIA: dict[str, str] = {
    "score": "grow c while a user score(centers, widths) (lower is better) improves",
    "objective": "grow c until the FCM objective per sample H/N falls to objective_threshold",
}

#: What :func:`kmeans` does with a cluster that loses all its samples.
EMPTY_CLUSTER_STRATEGIES: dict[str, str] = {
    "farthest": "move the centre to the sample farthest from its own centre",
    "keep": "keep the previous centre",
}


class KMeansResult(NamedTuple):
    """Result of :func:`kmeans`.

    Attributes:
        centers: ``(c, d)`` final centres (eq 15).
        labels: ``(N,)`` int64 index of the nearest centre of each sample (eq 14).
        inertia: sum of squared distances of the samples to their nearest centre.
        n_iter: number of centre updates performed.
        converged: whether the stopping rule was met before ``max_iter``.
    """

    centers: Tensor
    labels: Tensor
    inertia: float
    n_iter: int
    converged: bool


class FCMResult(NamedTuple):
    """Result of :func:`fcm`.

    Attributes:
        centers: ``(c, d)`` final centres.
        membership: ``(N, c)`` memberships of eq 17 for ``centers``; rows sum to 1.
        objective: ``(n_iter + 1,)`` float64 history of H(U, C) (eq 16), non-increasing.
        n_iter: number of centre updates (eq 18) performed.
        converged: whether the stopping rule was met before ``max_iter``.
    """

    centers: Tensor
    membership: Tensor
    objective: Tensor
    n_iter: int
    converged: bool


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


# --------------------------------------------------------------------------------------------
# Input checks (once, at the door)
# --------------------------------------------------------------------------------------------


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
    if at_most_n and c > Z.shape[0]:
        raise ValueError(
            f"init has c={c} centres but Z has only N={Z.shape[0]} samples; use c <= N."
        )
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


# --------------------------------------------------------------------------------------------
# Kernels
# --------------------------------------------------------------------------------------------


def _sq_dist(Z: Tensor, z_sq: Tensor, C: Tensor) -> Tensor:
    """Squared distances (N, c) as ‖z‖² − 2 z·c + ‖c‖²: one matmul, O(N·c) memory.

    Rounding can make the expansion slightly negative; clamping at the smallest normal number
    (not 0) keeps later reciprocals and logs finite.
    """
    D = torch.addmm((C * C).sum(1).unsqueeze(0), Z, C.T, alpha=-2.0)
    D.add_(z_sq.unsqueeze(1))
    return D.clamp_(min=torch.finfo(Z.dtype).tiny)


def _membership_from_sq_dist(D: Tensor, m: float) -> Tensor:
    """Eq 17 from squared distances, scaled by each row's minimum so nothing overflows.

    u_ik = (D_min,k / D_ik)^(1/(m-1)) / Σ_j (D_min,k / D_jk)^(1/(m-1)): every ratio lies in
    (0, 1] and at least one equals 1, so a sample sitting on a centre (D clamped to `tiny`)
    gets membership 1 there — shared equally among coincident centres — and never NaN.
    """
    R = D.amin(1, keepdim=True) / D
    if m != 2.0:
        R.pow_(1.0 / (m - 1.0))
    return R.div_(R.sum(1, keepdim=True))


def _weighted_means(W: Tensor, Z: Tensor, previous: Tensor) -> Tensor:
    """Σ_k W_ki z_k / Σ_k W_ki (eqs 15, 18); a column whose weights all vanish keeps its centre."""
    mass = W.sum(0)
    C = (W.T @ Z) / mass.clamp(min=torch.finfo(Z.dtype).tiny).unsqueeze(1)
    return torch.where((mass > 0).unsqueeze(1), C, previous)


def _centred(Z: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    # Centring first limits the cancellation in ‖z‖² − 2 z·c + ‖c‖² for data far from 0.
    mean = Z.mean(0)
    Zc = Z - mean
    return Zc, (Zc * Zc).sum(1), mean


def fcm_membership(Z: Tensor, centers: Tensor, m: float = 2.0) -> Tensor:
    """FCM memberships of samples for given centres (eq 17).

    Args:
        Z: samples.
        centers: cluster centres.
        m: weighting exponent, > 1.

    Returns:
        Memberships; each row sums to 1. A sample exactly on a centre gets membership 1 there.

    Shape:
        ``Z``: ``(N, d)``; ``centers``: ``(c, d)``; returns ``(N, c)``.

    Raises:
        TypeError, ValueError: on non-tensor, non-float, wrongly shaped or non-finite input,
            or ``m <= 1``.
    """
    Z = _check_samples(Z)
    C = _check_init(centers, Z, at_most_n=False)
    m = _check_m(m)
    Zc, z_sq, mean = _centred(Z)
    return _membership_from_sq_dist(_sq_dist(Zc, z_sq, C - mean), m)


def fuzzy_widths(Z: Tensor, centers: Tensor, membership: Tensor, m: float = 2.0) -> Tensor:
    """One Gaussian width per cluster from its fuzzy spread.

    The fuzzy variance per dimension of cluster l is
    ``σ_l² = Σ_k u_lk^m ‖z_k − c_l‖² / (d · Σ_k u_lk^m)`` (the trace of the Gustafson–Kessel fuzzy
    covariance over d). The scheduler uses ``μ_l = exp(−‖z − c_l‖² / s_l²)`` (eq 10), a Gaussian of
    variance ``s_l²/2`` per dimension, so the matching width is ``s_l = sqrt(2) · σ_l``.

    Args:
        Z: samples.
        centers: cluster centres.
        membership: FCM memberships (e.g. from :func:`fcm`).
        m: the weighting exponent the memberships were computed with.

    Returns:
        Widths ``s_l > 0`` (zero only if every sample of non-zero weight sits on the centre).

    Shape:
        ``Z``: ``(N, d)``; ``centers``: ``(c, d)``; ``membership``: ``(N, c)``; returns ``(c,)``.
    """
    Zc, z_sq, mean = _centred(Z)
    D = _sq_dist(Zc, z_sq, centers.to(Z) - mean)
    Um = membership.to(Z).pow(m)
    var = (Um * D).sum(0) / (Z.shape[1] * Um.sum(0).clamp(min=torch.finfo(Z.dtype).tiny))
    return (2.0 * var).sqrt()


# --------------------------------------------------------------------------------------------
# K-means and FCM
# --------------------------------------------------------------------------------------------


def kmeans(
    Z: Tensor,
    init: Tensor,
    *,
    max_iter: int = 300,
    tol: float = 1e-4,
    empty: str = "farthest",
) -> KMeansResult:
    """Lloyd's K-means from given initial centres (eqs 14–15).

    Each iteration assigns every sample to its nearest centre (eq 14, Euclidean distance) and
    moves every centre to the mean of its samples (eq 15). It stops when the assignment no
    longer changes, when the total squared centre shift is at most
    ``tol · mean_t Var(Z[:, t])`` (scikit-learn's rule), or after ``max_iter`` updates. The
    returned labels and inertia are recomputed for the returned centres.

    Ties go to the lowest centre index. Duplicate samples simply count with their multiplicity.

    Args:
        Z: samples.
        init: initial centres; cast to ``Z``'s dtype and device.
        max_iter: maximum number of centre updates, >= 1.
        tol: relative tolerance on the centre shift, >= 0.
        empty: what happens to a cluster that loses all its samples (see
            :data:`EMPTY_CLUSTER_STRATEGIES`): ``"farthest"`` (default) moves it to the sample
            farthest from its own centre (several empty clusters take the farthest, the second
            farthest, ...); ``"keep"`` leaves it where it was. Both are deterministic.

    Returns:
        :class:`KMeansResult` ``(centers, labels, inertia, n_iter, converged)``.

    Shape:
        ``Z``: ``(N, d)``; ``init``: ``(c, d)``; ``centers``: ``(c, d)``; ``labels``: ``(N,)``.

    Raises:
        TypeError: non-tensor or non-float ``Z``/``init``, non-int ``max_iter``.
        ValueError: wrong shapes, NaN/Inf, ``c > N``, ``c < 1``, bad ``tol``/``empty``.
    """
    Z = _check_samples(Z)
    C = _check_init(init, Z)
    max_iter = check_int(max_iter, "max_iter", 1)
    tol = check_real(tol, "tol", low=0.0)
    empty = check_option(empty, EMPTY_CLUSTER_STRATEGIES, "empty")

    Zc, z_sq, mean = _centred(Z)
    C = C - mean
    c = C.shape[0]
    shift_tol = tol * float(Zc.var(0, unbiased=False).mean())
    labels_prev: Tensor | None = None
    converged = False
    n_iter = 0
    for _ in range(max_iter):
        D = _sq_dist(Zc, z_sq, C)
        dmin, labels = D.min(1)
        if labels_prev is not None and torch.equal(labels, labels_prev):
            converged = True
            break
        # A one-hot matmul, not index_add_: deterministic on every device.
        onehot = torch.nn.functional.one_hot(labels, c).to(Zc.dtype)
        C_new = _weighted_means(onehot, Zc, C)
        if empty == "farthest":
            empties = (onehot.sum(0) == 0).nonzero().flatten().tolist()
            if empties:
                dmin = dmin.clone()
                for j in empties:
                    k = int(dmin.argmax())
                    C_new[j] = Zc[k]
                    dmin[k] = -1.0
        shift = float(((C_new - C) ** 2).sum())
        C = C_new
        n_iter += 1
        labels_prev = labels
        if shift <= shift_tol:
            converged = True
            break
    D = _sq_dist(Zc, z_sq, C)
    dmin, labels = D.min(1)
    return KMeansResult(C + mean, labels, float(dmin.sum()), n_iter, converged)


def _generator(random_state: Any, device: torch.device) -> torch.Generator | None:
    if random_state is None or isinstance(random_state, torch.Generator):
        return random_state
    if isinstance(random_state, bool) or not isinstance(random_state, int):
        raise TypeError(
            "random_state must be None, an int seed or a torch.Generator; got "
            f"{type(random_state).__name__}."
        )
    g = torch.Generator(device=device)
    g.manual_seed(random_state)
    return g


def fcm(
    Z: Tensor,
    init: Tensor | int,
    *,
    m: float = 2.0,
    tol: float = 1e-6,
    max_iter: int = 300,
    random_state: int | torch.Generator | None = None,
) -> FCMResult:
    """Fuzzy C-means (eqs 16–18).

    Alternates the membership update (eq 17) and the centre update (eq 18). Entry ``l`` of the
    objective history is ``H_l = H(U_l, C_l)`` (eq 16) with ``U_l`` the memberships of the
    centres ``C_l``; it never increases. The loop stops when
    ``|H_l − H_{l−1}| ≤ tol · H_{l−1}`` (relative, so the same ``tol`` fits any N; the paper's
    absolute δ corresponds to ``tol = δ / H``) or after ``max_iter`` centre updates. The returned
    centres and memberships always belong together (U is eq 17 of the returned C).

    Args:
        Z: samples.
        init: either initial centres ``(c, d)`` — deterministic, as SKFCM uses it — or an int
            ``c``, in which case a random membership matrix (uniform, rows normalised) is drawn
            from ``random_state`` and the first centres follow from eq 18: the classic FCM.
        m: weighting exponent, > 1 (paper: 2).
        tol: relative tolerance on the change of H, >= 0.
        max_iter: maximum number of centre updates, >= 1.
        random_state: only used when ``init`` is an int: an int seed or a ``torch.Generator``
            for a reproducible draw; ``None`` draws from torch's global generator.

    Returns:
        :class:`FCMResult` ``(centers, membership, objective, n_iter, converged)``.

    Shape:
        ``Z``: ``(N, d)``; ``init``: ``(c, d)`` or int; ``centers``: ``(c, d)``;
        ``membership``: ``(N, c)``; ``objective``: ``(n_iter + 1,)``.

    Raises:
        TypeError: non-tensor or non-float ``Z``/``init``; bad ``random_state`` type.
        ValueError: wrong shapes, NaN/Inf, ``c < 1``, ``c > N``, ``m <= 1``, bad ``tol``.
    """
    Z = _check_samples(Z)
    m = _check_m(m)
    tol = check_real(tol, "tol", low=0.0)
    max_iter = check_int(max_iter, "max_iter", 1)
    Zc, z_sq, mean = _centred(Z)
    if isinstance(init, Tensor):
        C = _check_init(init, Z) - mean
    else:
        c = check_int(init, "init (number of clusters c)", 1)
        if c > Z.shape[0]:
            raise ValueError(
                f"init asks for c={c} clusters but Z has only N={Z.shape[0]} samples; use c <= N."
            )
        g = _generator(random_state, Z.device)
        U0 = torch.rand(Z.shape[0], c, generator=g, dtype=Z.dtype, device=Z.device)
        U0 = U0 / U0.sum(1, keepdim=True)
        C = _weighted_means(
            U0.pow(m), Zc, torch.zeros(c, Z.shape[1], dtype=Z.dtype, device=Z.device)
        )

    history: list[float] = []
    converged = False
    n_iter = 0
    while True:
        D = _sq_dist(Zc, z_sq, C)
        U = _membership_from_sq_dist(D, m)
        Um = U * U if m == 2.0 else U.pow(m)
        H = float(torch.dot(Um.reshape(-1), D.reshape(-1)))
        if history and abs(history[-1] - H) <= tol * abs(history[-1]):
            history.append(H)
            converged = True
            break
        history.append(H)
        if n_iter >= max_iter:
            break
        C = _weighted_means(Um, Zc, C)
        n_iter += 1
    objective = torch.tensor(history, dtype=torch.float64)
    return FCMResult(C + mean, U, objective, n_iter, converged)


# --------------------------------------------------------------------------------------------
# Satisfactory-FCM candidates
# --------------------------------------------------------------------------------------------


def satisfactory_candidates(
    Z: Tensor,
    *,
    delta: float,
    alpha_w: float = 0.5,
    max_centers: int = 100,
) -> CandidateResult:
    """Candidate centres of the satisfactory FCM (Table 1, step 2; SPEC §3 step 1).

    The first centre is the sample nearest the mean of ``Z`` (lowest index on ties); the second
    is the sample farthest from the first — which is what the weighted rule below picks with one
    centre. Weights are ``w_1 = 1, w_2 = α_w, w_{c+1} = w_c · α_w``. Then repeat:
    ``d_j = min_i w_i ‖z_j − c_i‖``; stop if ``max_j d_j < delta``, else add the sample
    ``argmax_j d_j``. The search always returns at least 2 centres; it stops at ``max_centers``
    with a warning. Because ``w_c → 0`` the loop ends for any ``delta > 0``. Duplicate samples
    are fine: a copy of a centre has ``d_j = 0`` and is never picked.

    Args:
        Z: samples (standardised, so that ``delta`` is in units of standard deviations).
        delta: stopping threshold on the largest weighted distance, > 0 (absolute).
        alpha_w: weight decay factor, in (0, 1).
        max_centers: cap on the number of centres, >= 2.

    Returns:
        :class:`CandidateResult`.

    Shape:
        ``Z``: ``(N, d)``; ``centers``: ``(c, d)``.

    Raises:
        TypeError, ValueError: bad ``Z`` (also N < 2 or a constant column), ``delta <= 0``,
            ``alpha_w`` outside (0, 1), ``max_centers < 2``.
    """
    Z = _check_samples(Z, min_rows=2)
    _check_spread(Z)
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
        idx,
        torch.tensor(weights, dtype=Z.dtype, device=Z.device),
        torch.tensor(max_d, dtype=torch.float64),
        reached,
    )


# --------------------------------------------------------------------------------------------
# Estimators
# --------------------------------------------------------------------------------------------


@dataclass
class _Fit:
    n_clusters: int
    kmeans_centers: Tensor | None
    centers: Tensor
    membership: Tensor
    objective: Tensor
    n_iter: int
    widths: Tensor


def _data_scale(Z: Tensor) -> float:
    """RMS distance of the samples to their centroid: the unit of the collapse threshold."""
    Zc = Z - Z.mean(0)
    return math.sqrt(float((Zc * Zc).sum(1).mean()))


def _collapse(centers: Tensor, threshold: float) -> dict[str, Any] | None:
    """Pairs of centres closer than ``threshold``, or None. Uses c×c distances only."""
    dist = torch.cdist(centers, centers)
    c = centers.shape[0]
    iu = torch.triu_indices(c, c, offset=1, device=centers.device)
    pd = dist[iu[0], iu[1]]
    if pd.numel() == 0:
        return None
    close = (pd < threshold).nonzero().flatten()
    if close.numel() == 0:
        return None
    pairs = [(int(iu[0, k]), int(iu[1, k])) for k in close]
    return {
        "n_clusters": c,
        "pairs": pairs,
        "min_distance": float(pd.min()),
        "threshold": threshold,
    }


def _min_pair_distance(centers: Tensor) -> float:
    c = centers.shape[0]
    if c < 2:
        return math.inf
    dist = torch.cdist(centers, centers)
    iu = torch.triu_indices(c, c, offset=1, device=centers.device)
    return float(dist[iu[0], iu[1]].min())


def _split_init(Z: Tensor, km: KMeansResult) -> Tensor:
    """c+1 initial centres for K-means: split the cluster of largest squared error in two.

    The two halves start at ``c_j ± sqrt(2/π)·σ·v`` along the cluster's principal direction v
    (σ² its variance there; ± sqrt(2/π)σ are the means of the two halves of a Gaussian). This is
    deterministic and, unlike the farthest point, does not push new centres to the data edge.
    """
    C, labels = km.centers, km.labels
    c = C.shape[0]
    diff = Z - C[labels]
    sse = torch.zeros(c, dtype=Z.dtype, device=Z.device).index_add_(0, labels, (diff * diff).sum(1))
    j = int(sse.argmax())
    members = diff[labels == j]
    if members.shape[0] < 2:
        v = torch.zeros(Z.shape[1], dtype=Z.dtype, device=Z.device)
        v[0] = 1.0
        step = torch.zeros((), dtype=Z.dtype, device=Z.device)
    else:
        cov = members.T @ members / members.shape[0]
        evals, evecs = torch.linalg.eigh(cov)
        v = evecs[:, -1]
        v = v * torch.sign(v[v.abs().argmax()])  # fix eigh's arbitrary sign
        step = math.sqrt(2.0 / math.pi) * evals[-1].clamp(min=0).sqrt()
    new = torch.cat([C, (C[j] - step * v).unsqueeze(0)], 0)
    new[j] = C[j] + step * v
    return new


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
        Z = _check_samples(Z, min_rows=2)
        _check_spread(Z)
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


class SKFCM:
    """SKFCM hybrid clustering: candidates → K-means → FCM, growing c by one (SPEC §3, Table 1).

    1. :func:`satisfactory_candidates` gives ``c0`` deterministic candidate centres.
    2. :func:`kmeans` refines them (removes the farthest-point "marginalisation", paper Fig. 1).
    3. :func:`fcm` starts from the K-means centres (U computed, not drawn).
    4. The rule count grows by one: K-means on ``c + 1`` clusters, initialised by splitting the
       cluster of largest squared error along its principal direction (deterministic, not the
       farthest point), then FCM again. Growth stops

       - ``criterion="score"`` (default): when ``score(centers, widths)`` (lower is better, e.g.
         the held-out one-step error of a model built with them) fails to improve on the best so
         far by more than ``rel_tol`` (relative) ``patience`` times in a row; the best c is kept;
       - ``criterion="objective"``: at the first c with ``H / N <= objective_threshold`` (H of
         eq 16 per sample, so the threshold does not depend on N); that c is kept;
       - at ``max_clusters`` (with a warning if the objective threshold was not met);
       - when FCM collapses centres onto each other (a pair closer than ``collapse_tol`` × the
         RMS radius of Z — FCM with m = 2 in dimension >= 5 does this). The collapsed fit is not
         kept (unless it is the first one), nothing is merged, and ``collapse_`` reports it.

    Args:
        delta: candidate-search threshold (absolute, units of ``Z``), > 0.
        alpha_w: weight decay of new candidates, in (0, 1).
        criterion: ``"score"`` or ``"objective"`` (see :data:`CRITERIA`).
        objective_threshold: threshold on ``H / N`` for ``criterion="objective"``.
        m: FCM weighting exponent, > 1.
        rel_tol: relative improvement of the score below which growth stops, >= 0.
        patience: consecutive non-improving c before stopping, >= 1.
        max_clusters: cap on c, >= 2.
        collapse_tol: collapse distance relative to the RMS radius of Z, >= 0.
        fcm_tol, fcm_max_iter: FCM stopping rule (see :func:`fcm`).
        kmeans_tol, kmeans_max_iter: K-means stopping rule (see :func:`kmeans`).

    Attributes (after ``fit``):
        cluster_centers_ ``(c, d)``: FCM centres of the chosen c.
        membership_ ``(N, c)``, n_clusters_, objective_ (FCM history of H at the chosen c),
        n_iter_ (FCM iterations at the chosen c), widths_ ``(c,)`` (:func:`fuzzy_widths`),
        kmeans_centers_ ``(c, d)``: the K-means centres FCM started from,
        candidates_: :class:`CandidateResult`,
        history_: one dict per c tried, with ``n_clusters``, ``objective`` (final H),
        ``objective_per_sample``, ``score`` (or None), ``fcm_n_iter``, ``kmeans_n_iter``,
        ``min_center_distance``, ``collapsed``,
        collapse_: ``None`` or a dict ``{n_clusters, pairs, min_distance, threshold}`` for the
        collapse that ended the growth,
        stop_reason_: ``"no_improvement"``, ``"threshold"``, ``"max_clusters"``,
        ``"collapse"`` or ``"n_samples"``.
    """

    def __init__(
        self,
        delta: float = 1.0,
        alpha_w: float = 0.5,
        *,
        criterion: str = "score",
        objective_threshold: float | None = None,
        m: float = 2.0,
        rel_tol: float = 1e-3,
        patience: int = 1,
        max_clusters: int = 30,
        collapse_tol: float = 1e-2,
        fcm_tol: float = 1e-6,
        fcm_max_iter: int = 300,
        kmeans_tol: float = 1e-4,
        kmeans_max_iter: int = 300,
    ) -> None:
        self.delta = delta
        self.alpha_w = alpha_w
        self.criterion = criterion
        self.objective_threshold = objective_threshold
        self.m = m
        self.rel_tol = rel_tol
        self.patience = patience
        self.max_clusters = max_clusters
        self.collapse_tol = collapse_tol
        self.fcm_tol = fcm_tol
        self.fcm_max_iter = fcm_max_iter
        self.kmeans_tol = kmeans_tol
        self.kmeans_max_iter = kmeans_max_iter

    def _validate(self, score: ScoreFn | None) -> tuple[str, float | None]:
        criterion = check_option(self.criterion, CRITERIA, "criterion")
        _check_m(self.m)
        check_real(self.rel_tol, "rel_tol", low=0.0)
        check_int(self.patience, "patience", 1)
        check_int(self.max_clusters, "max_clusters", 2)
        check_real(self.collapse_tol, "collapse_tol", low=0.0)
        threshold = None
        if criterion == "score":
            if score is None or not callable(score):
                raise ValueError(
                    "criterion='score' needs fit(Z, score=...) with a callable "
                    "score(centers, widths) -> float (lower is better); got "
                    f"{type(score).__name__}. Pass one, or use criterion='objective' with "
                    "objective_threshold."
                )
        else:
            if self.objective_threshold is None:
                raise ValueError(
                    "criterion='objective' needs objective_threshold (a threshold on H/N, the "
                    "FCM objective per sample); got None."
                )
            threshold = check_real(self.objective_threshold, "objective_threshold", low=0.0)
        return criterion, threshold

    def _one(self, Z: Tensor, init: Tensor) -> tuple[_Fit, KMeansResult]:
        km = kmeans(Z, init, max_iter=self.kmeans_max_iter, tol=self.kmeans_tol)
        res = fcm(Z, km.centers, m=float(self.m), tol=self.fcm_tol, max_iter=self.fcm_max_iter)
        widths = fuzzy_widths(Z, res.centers, res.membership, float(self.m))
        fit = _Fit(
            km.centers.shape[0],
            km.centers,
            res.centers,
            res.membership,
            res.objective,
            res.n_iter,
            widths,
        )
        return fit, km

    def fit(self, Z: Tensor, score: ScoreFn | None = None) -> SKFCM:
        """Choose the centres, the number of rules and the initial widths.

        Args:
            Z: standardised antecedent samples ``(N, d)``.
            score: ``score(centers (c, d), widths (c,)) -> float``, lower is better; required
                for ``criterion="score"``, ignored otherwise. A non-finite score counts as no
                improvement (with a warning).

        Returns:
            self.

        Raises:
            TypeError, ValueError: bad input or settings.
        """
        Z = _check_samples(Z, min_rows=2)
        _check_spread(Z)
        criterion, threshold = self._validate(score)
        N = Z.shape[0]
        max_clusters = min(int(self.max_clusters), N)
        threshold_collapse = float(self.collapse_tol) * _data_scale(Z)

        cand = satisfactory_candidates(
            Z, delta=self.delta, alpha_w=self.alpha_w, max_centers=max_clusters
        )
        history: list[dict[str, Any]] = []
        best: _Fit | None = None
        best_score = math.inf
        bad = 0
        collapse = None
        stop = "max_clusters"
        init = cand.centers
        while True:
            fit, km = self._one(Z, init)
            c = fit.n_clusters
            H = float(fit.objective[-1])
            found = _collapse(fit.centers, threshold_collapse)
            rec: dict[str, Any] = {
                "n_clusters": c,
                "objective": H,
                "objective_per_sample": H / N,
                "score": None,
                "fcm_n_iter": fit.n_iter,
                "kmeans_n_iter": km.n_iter,
                "min_center_distance": _min_pair_distance(fit.centers),
                "collapsed": found is not None,
            }
            history.append(rec)
            if found is not None:
                collapse, stop = found, "collapse"
                if best is None:
                    best = fit
                    warnings.warn(
                        f"SKFCM: FCM collapsed centres {found['pairs']} at the first c={c} "
                        f"(min distance {found['min_distance']:.3g} < {threshold_collapse:.3g}); "
                        "the fit is kept, see collapse_. Try a larger delta or a smaller m.",
                        stacklevel=2,
                    )
                break
            if criterion == "score":
                assert score is not None  # checked in _validate
                s = float(score(fit.centers, fit.widths))
                if not math.isfinite(s):
                    warnings.warn(
                        f"SKFCM: score is {s} at c={c}; counted as no improvement.", stacklevel=2
                    )
                    s = math.inf
                rec["score"] = s
                if best is None or s < best_score - float(self.rel_tol) * abs(best_score):
                    best, best_score, bad = fit, s, 0
                else:
                    bad += 1
                    if bad >= int(self.patience):
                        stop = "no_improvement"
                        break
            else:
                best = fit
                if threshold is not None and H / N <= threshold:
                    stop = "threshold"
                    break
            if c >= max_clusters:
                stop = "max_clusters" if c < N else "n_samples"
                if criterion == "objective":
                    warnings.warn(
                        f"SKFCM: H/N={H / N:.4g} still above objective_threshold={threshold} at "
                        f"max_clusters={max_clusters}.",
                        stacklevel=2,
                    )
                break
            init = _split_init(Z, km)

        assert best is not None  # the loop runs at least once and always sets it
        self.candidates_ = cand
        self.kmeans_centers_ = best.kmeans_centers
        self.cluster_centers_ = best.centers
        self.membership_ = best.membership
        self.n_clusters_ = best.n_clusters
        self.objective_ = best.objective
        self.n_iter_ = best.n_iter
        self.widths_ = best.widths
        self.history_ = history
        self.collapse_ = collapse
        self.stop_reason_ = stop
        return self
