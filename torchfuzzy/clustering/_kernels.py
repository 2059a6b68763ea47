"""Distance and membership kernels shared by K-means, FCM and the estimators.

No input checks here (the public functions check at the door). Everything is vectorised over the
samples with O(N·c) memory: squared distances come from one matmul, never an N×N matrix. The
callers centre ``Z`` first (:func:`_centred`) to limit cancellation in the distance expansion.

Shape:
    - ``Z``: ``(N, d)`` samples (centred); ``z_sq``: ``(N,)`` their squared norms.
    - ``C`` (centres): ``(c, d)``; squared distances ``D``, memberships and weights ``W``:
      ``(N, c)``.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from ..distributed import all_sum, gather_rows, row_mean, row_offset, world_size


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


def _weighted_means(W: Tensor, Z: Tensor, previous: Tensor, sharded: bool = False) -> Tensor:
    """Σ_k W_ki z_k / Σ_k W_ki (eqs 15, 18); a column whose weights all vanish keeps its centre.
    ``sharded``: ``Z`` is this process's share of the samples, the sums run over every share."""
    mass, moment = W.sum(0), W.T @ Z
    if sharded:
        mass, moment = all_sum(mass), all_sum(moment)
    C = moment / mass.clamp(min=torch.finfo(Z.dtype).tiny).unsqueeze(1)
    return torch.where((mass > 0).unsqueeze(1), C, previous)


def _centred(Z: Tensor, sharded: bool = False) -> tuple[Tensor, Tensor, Tensor]:
    # Centring first limits the cancellation in ‖z‖² − 2 z·c + ‖c‖² for data far from 0.
    mean = row_mean(Z) if sharded else Z.mean(0)
    Zc = Z - mean
    return Zc, (Zc * Zc).sum(1), mean


# Above this many samples, K-means iterates and the candidate search runs on every s-th sample
# (s the smallest stride that leaves at most this many): evenly spread over a recording, and
# deterministic. FCM, the widths and K-means' returned labels still use every sample, so SKFCM's
# final pass sees all the data. Below it nothing changes (DaISy recordings have ~1e3 samples).
# Across processes this subsample (of the rows of every process, in rank order) is what is
# gathered, so the sequential searches run alike on every rank on at most this many rows.
MAX_SAMPLES = 50_000


def _stride(n: int, max_samples: int | None) -> int:
    return 1 if max_samples is None or n <= max_samples else -(-n // max_samples)


def _subsample(Z: Tensor, max_samples: int | None) -> tuple[Tensor, int]:
    """``(rows, s)``: every s-th row of ``Z`` with s = ceil(N / max_samples), ``Z`` itself when N
    is at most ``max_samples`` (or it is ``None``). In a sharded fit N counts every process's
    rows, and every process gets the same rows (a new tensor, never ``Z``)."""
    if world_size() == 1:
        s = _stride(Z.shape[0], max_samples)
        return (Z if s == 1 else Z[::s]), s
    first, total = row_offset(Z.shape[0], like=Z)
    s = _stride(total, max_samples)
    return gather_rows(Z[(-first) % s :: s]), s


# Distances between centres (c×c, never N×N): the collapse report of the estimators.


def _data_scale(Z: Tensor) -> float:
    """RMS distance of the samples to their centroid (over every process's in a sharded fit):
    the unit of the collapse threshold."""
    Zc = Z - row_mean(Z)
    return math.sqrt(float(row_mean((Zc * Zc).sum(1))))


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
