"""Lloyd's K-means from given initial centres (paper eqs 14–15).

SKFCM uses it to refine the satisfactory-FCM candidates and, when the rule count grows, to place
the new centre. Deterministic: no random initialisation, ties go to the lowest centre index.

Shape:
    - ``Z``: ``(N, d)`` samples; ``init`` and ``centers``: ``(c, d)``; ``labels``: ``(N,)`` int64.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from .._checks import check_int, check_option, check_real
from ..distributed import all_sum
from ._checks import _check_init, _check_samples
from ._kernels import MAX_SAMPLES, _centred, _sq_dist, _subsample, _weighted_means

__all__ = ["EMPTY_CLUSTER_STRATEGIES", "KMeansResult", "kmeans"]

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


def kmeans(
    Z: Tensor,
    init: Tensor,
    *,
    max_iter: int = 300,
    tol: float = 1e-4,
    empty: str = "farthest",
    max_samples: int | None = MAX_SAMPLES,
) -> KMeansResult:
    """Lloyd's K-means from given initial centres (eqs 14–15).

    Each iteration assigns every sample to its nearest centre (eq 14, Euclidean distance) and
    moves every centre to the mean of its samples (eq 15). It stops when the assignment no
    longer changes, when the total squared centre shift is at most
    ``tol · mean_t Var(Z[:, t])`` (scikit-learn's rule), or after ``max_iter`` updates. The
    returned labels and inertia are recomputed for the returned centres.

    Ties go to the lowest centre index. Duplicate samples simply count with their multiplicity.

    With more than ``max_samples`` samples the iterations run on every s-th one (s the smallest
    stride that leaves at most ``max_samples``; deterministic, evenly spread over a recording),
    so their cost no longer grows with N; the returned labels and inertia are those of every
    sample.

    Args:
        Z: samples.
        init: initial centres; cast to ``Z``'s dtype and device.
        max_iter: maximum number of centre updates, >= 1.
        tol: relative tolerance on the centre shift, >= 0.
        empty: what happens to a cluster that loses all its samples (see
            :data:`EMPTY_CLUSTER_STRATEGIES`): ``"farthest"`` (default) moves it to the sample
            farthest from its own centre (several empty clusters take the farthest, the second
            farthest, ...); ``"keep"`` leaves it where it was. Both are deterministic.
        max_samples: iterate on a stride subsample above this many samples (``None``: never).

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
    max_samples = check_int(max_samples, "max_samples", 1, allow_none=True)

    Z_all = Z
    Z, _ = _subsample(Z, max_samples)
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
    if Z is not Z_all:  # labels and inertia of every sample, not only of the subsample
        Zc = Z_all - mean
        z_sq = (Zc * Zc).sum(1)
    D = _sq_dist(Zc, z_sq, C)
    dmin, labels = D.min(1)
    return KMeansResult(C + mean, labels, float(all_sum(dmin.sum())), n_iter, converged)
