"""Fuzzy C-means (paper eqs 16–18), its memberships (eq 17) and the Gaussian widths they imply.

:func:`fcm` starts from given centres (deterministic, as SKFCM uses it) or from a random
membership matrix (the classic FCM the paper criticises, reproducible through ``random_state``).

Shape:
    - ``Z``: ``(N, d)`` samples; ``centers``: ``(c, d)``; ``membership``: ``(N, c)``, rows summing
      to 1; widths: ``(c,)``; ``objective``: ``(n_iter + 1,)`` float64.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch
from torch import Tensor

from .._checks import check_int, check_real
from ..distributed import all_sum
from ._checks import _check_init, _check_m, _check_samples
from ._kernels import _centred, _membership_from_sq_dist, _sq_dist, _weighted_means

__all__ = ["FCMResult", "fcm", "fcm_membership", "fuzzy_widths"]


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
    Zc, z_sq, mean = _centred(Z, sharded=True)
    D = _sq_dist(Zc, z_sq, centers.to(Z) - mean)
    Um = membership.to(Z).pow(m)
    mass = all_sum(torch.stack([(Um * D).sum(0), Um.sum(0)]))  # over every process's samples
    var = mass[0] / (Z.shape[1] * mass[1].clamp(min=torch.finfo(Z.dtype).tiny))
    return (2.0 * var).sqrt()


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
    Zc, z_sq, mean = _centred(Z, sharded=True)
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
            U0.pow(m), Zc, torch.zeros(c, Z.shape[1], dtype=Z.dtype, device=Z.device), True
        )

    history: list[float] = []
    converged = False
    n_iter = 0
    while True:
        D = _sq_dist(Zc, z_sq, C)
        U = _membership_from_sq_dist(D, m)
        Um = U * U if m == 2.0 else U.pow(m)
        H = float(all_sum(torch.dot(Um.reshape(-1), D.reshape(-1))))
        if history and abs(history[-1] - H) <= tol * abs(history[-1]):
            history.append(H)
            converged = True
            break
        history.append(H)
        if n_iter >= max_iter:
            break
        C = _weighted_means(Um, Zc, C, sharded=True)
        n_iter += 1
    objective = torch.tensor(history, dtype=torch.float64)
    return FCMResult(C + mean, U, objective, n_iter, converged)
