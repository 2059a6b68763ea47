"""Takagi–Sugeno consequents: one local linear model per rule, and their least-squares solve.

Each rule l computes y_l(k) = θ_l · φ̃(k), where φ̃ = φ (or [φ, 1] with ``bias=True``), and the
global output is ŷ(k) = Σ_l μ̄_l(k) y_l(k) (paper eqs 12–13, 19). Given the memberships the model
is linear in θ, so θ is the weighted global least-squares solution of eq 20 with the design

    X[k, (l, j)] = μ̄_l(k) · φ̃_j(k),        θ = argmin ‖X vec(θ) - y‖²  (+ ridge).

The raw θ here multiplies φ as it comes; the paper's sign convention for the y-lags
(y_l = -Σ a_li Δ^α y(k-i) + …) is applied by :meth:`FractionalTSModel.rules`.

Shape:
    phi ``(batch, time, p)``, memberships ``(batch, time, n_rules)``, target ``(batch, time, 1)``;
    θ ``(n_rules, p + bias)``; output ``(batch, time, 1)``.
"""

from __future__ import annotations

import warnings

import torch
from torch import Tensor, nn

from ._checks import check_finite, check_floating
from .distributed import all_int, all_sum, world_size

__all__ = ["IllConditionedWarning", "TSConsequent", "solve_consequents"]

DEFAULT_RIDGE = 1e-10


class IllConditionedWarning(UserWarning):
    """The normal equations were not numerically positive definite; lstsq was used instead."""


def solve_consequents(
    phi: Tensor,
    memberships: Tensor,
    target: Tensor,
    *,
    ridge: float = DEFAULT_RIDGE,
    bias: bool = False,
) -> Tensor:
    """Closed-form weighted global least squares for the consequents (paper eq 20).

    The normal equations A = XᵀX, b = Xᵀy are Jacobi-equilibrated, D = diag(A)^(1/2), and
    solved as (D⁻¹AD⁻¹ + ridge·I) z = D⁻¹b, θ = D⁻¹z. The ridge is therefore relative and
    scale-invariant: it equals the penalty ridge · Σ_j A_jj θ_j², unchanged when any regressor
    column, or the target, is rescaled. Columns that carry no data (a rule with no membership
    mass) get θ = 0. Cholesky (``torch.linalg.cholesky_ex``) is used when the equilibrated
    matrix is numerically positive definite with a reciprocal condition estimate above ~100·eps;
    otherwise a :class:`IllConditionedWarning` is issued and the (equivalent, ridge-augmented)
    problem is solved by ``torch.linalg.lstsq`` on the design itself, which does not square its
    condition number.

    Differentiable by autograd with respect to ``phi``, ``memberships`` and ``target`` (variable
    projection takes Jacobians through this solve). Runs on the inputs' device and dtype.

    Args:
        phi: regressors φ(k).
        memberships: normalised memberships μ̄(k) (rows summing to 1).
        target: the measured output y(k).
        ridge: relative ridge (>= 0); 0 gives the plain least-squares solution when the design
            has full column rank.
        bias: append a constant regressor (one offset c_l per rule).

    Returns:
        θ of shape ``(n_rules, p + bias)``.

    Shape:
        phi ``(batch, time, p)`` (or ``(N, p)``), memberships ``(batch, time, n_rules)``,
        target ``(batch, time, 1)`` or ``(batch, time)``; batch and time are flattened into one
        set of N equations.

    Raises:
        TypeError: a non-floating input.
        ValueError: mismatched shapes, non-finite data or a negative ridge.

    Warns:
        IllConditionedWarning: fewer equations than unknowns, or normal equations too
            ill-conditioned for Cholesky (then ``torch.linalg.lstsq`` solves them).
    """
    for name, t in (("phi", phi), ("memberships", memberships), ("target", target)):
        check_floating(t, name)
        check_finite(t, name)
    if not (isinstance(ridge, (int, float)) and ridge >= 0):
        raise ValueError(f"ridge must be a number >= 0, got {ridge!r}")
    if target.ndim == phi.ndim and target.shape[-1] == 1:
        target = target[..., 0]
    if phi.shape[:-1] != memberships.shape[:-1] or phi.shape[:-1] != target.shape:
        raise ValueError(
            "phi (..., p), memberships (..., n_rules) and target (..., 1) must share their "
            f"leading (batch, time) dimensions, got {tuple(phi.shape)}, "
            f"{tuple(memberships.shape)} and {tuple(target.shape)}"
        )
    n_rules = memberships.shape[-1]
    n_unknowns = n_rules * (phi.shape[-1] + int(bias))
    n_eq = all_int(target.numel(), like=target)  # over every process's rows
    if n_eq < n_unknowns:
        warnings.warn(
            f"the least-squares problem has {n_eq} equations for {n_unknowns} unknowns "
            f"({n_rules} rules × {phi.shape[-1] + int(bias)} regressors): θ is only "
            "determined by the ridge (or is the minimum-norm solution without one); use more "
            "data, fewer rules or shorter lags",
            IllConditionedWarning,
            stacklevel=2,
        )
        with warnings.catch_warnings():  # the lstsq fallback that follows is already explained
            warnings.simplefilter("ignore", IllConditionedWarning)
            return _solve_consequents(phi, memberships, target, ridge=float(ridge), bias=bias)
    return _solve_consequents(phi, memberships, target, ridge=float(ridge), bias=bias)


def _design(phi: Tensor, memberships: Tensor, bias: bool) -> Tensor:
    phi = phi.reshape(-1, phi.shape[-1])
    mu = memberships.reshape(-1, memberships.shape[-1]).to(phi.dtype)
    if bias:
        phi = torch.cat([phi, phi.new_ones(phi.shape[0], 1)], dim=-1)
    # X[k, l*q + j] = μ̄_l(k) φ̃_j(k): the row-wise Kronecker product of eq 19.
    # (explicit sizes: a process of a sharded fit may hold no rows of a sum)
    return (mu[:, :, None] * phi[:, None, :]).reshape(phi.shape[0], mu.shape[1] * phi.shape[1])


# Above this many equations the normal equations are summed over chunks of this many rows, so the
# design X (N × n_rules·p, and as many copies again under jacfwd's tangents) is never built whole:
# memory O(LS_CHUNK_ROWS · n_rules · p) at any N. At or below it X is built at once, as always
# (the same operations, so every result on recordings of this size is unchanged bit for bit).
LS_CHUNK_ROWS = 1 << 16


def _normal_equations(
    phi: Tensor, memberships: Tensor, y: Tensor, bias: bool
) -> tuple[Tensor, Tensor, Tensor | None]:
    """``(A, b, X)``: A = XᵀX and b = Xᵀy of the design X of eq 20, and X itself when it was
    built whole (``None`` when summed over chunks of ``LS_CHUNK_ROWS`` rows)."""
    phi = phi.reshape(-1, phi.shape[-1])
    mu = memberships.reshape(-1, memberships.shape[-1])
    n = phi.shape[0]
    if n <= LS_CHUNK_ROWS:
        X = _design(phi, mu, bias)
        y = y.to(X.dtype)
        return X.T @ X, X.T @ y, X
    A = b = None
    for start in range(0, n, LS_CHUNK_ROWS):
        rows = slice(start, start + LS_CHUNK_ROWS)
        Xc = _design(phi[rows], mu[rows], bias)
        yc = y[rows].to(Xc.dtype)
        A = Xc.T @ Xc if A is None else A + Xc.T @ Xc
        b = Xc.T @ yc if b is None else b + Xc.T @ yc
    return A, b, None


def _scaled_cholesky(A: Tensor, b: Tensor, ridge: float) -> tuple[Tensor, Tensor]:
    """``(θ, ok)`` of one-rule normal equations A θ = b, ``(..., p, p)`` and ``(..., p)``: each
    column scaled to a unit diagonal (a dead one by 1: one rule's energy is its own), ridged and
    solved by Cholesky, as :func:`_solve_consequents` does; ``ok`` ``(...)`` says where that
    was well conditioned (elsewhere θ is meaningless and the caller falls back)."""
    diag = torch.diagonal(A, dim1=-2, dim2=-1)
    d = torch.where(diag > 0, diag, 1.0).sqrt()
    M = A / (d[..., :, None] * d[..., None, :])
    M.diagonal(dim1=-2, dim2=-1).add_(ridge)
    L, info = torch.linalg.cholesky_ex(M)
    ld = torch.diagonal(L, dim1=-2, dim2=-1)
    eps = torch.finfo(A.dtype).eps
    ok = (info == 0) & (diag.amax(-1) > 0) & ((ld.amin(-1) / ld.amax(-1)) ** 2 > 100 * eps)
    return torch.cholesky_solve((b / d)[..., None], L)[..., 0] / d, ok


def _solve_one_rule(phi: Tensor, target: Tensor, *, ridge: float, bias: bool = False) -> Tensor:
    """θ ``(p,)`` of one rule whose membership is 1 on every row: :func:`_solve_consequents`
    bit for bit (the same scaled, ridged Cholesky solve, and its lstsq fallback where that is
    ill-conditioned), without building the multi-rule design, whose bookkeeping was a large
    part of each of the structure search's thousands of small solves. In several processes it
    is the general solve (the normal equations summed over them).

    ``phi`` ``(rows, p)``, ``target`` ``(rows,)``; ``bias`` appends the constant's column of
    ones (θ's last entry); no gradient needed.
    """
    if bias:
        phi = torch.cat([phi, phi.new_ones(phi.shape[0], 1)], dim=-1)
    ones = phi.new_ones(phi.shape[0], 1)
    if world_size() > 1:
        return _solve_consequents(phi, ones, target, ridge=ridge, bias=False)[0]
    theta, ok = _scaled_cholesky(phi.T @ phi, phi.T @ target, ridge)
    if bool(ok):
        return theta
    return _solve_consequents(phi, ones, target, ridge=ridge, bias=False)[0]


def _solve_one_rule_batch(phi: Tensor, target: Tensor, *, ridge: float) -> Tensor:
    """:func:`_solve_one_rule` of many systems at once, ``phi`` ``(n, rows, p)``, ``target``
    ``(n, rows)`` → θ ``(n, p)``: the same solve, batched (to rounding: a batched product may
    sum in another order); a system where it is ill-conditioned is solved alone by
    :func:`_solve_one_rule` (its lstsq fallback)."""
    theta, ok = _scaled_cholesky(phi.mT @ phi, (phi.mT @ target[..., None])[..., 0], ridge)
    for i in (~ok).nonzero()[:, 0].tolist():  # rare: each alone, with its fallback and warning
        theta[i] = _solve_one_rule(phi[i], target[i], ridge=ridge)
    return theta


def _solve_consequents(
    phi: Tensor, memberships: Tensor, target: Tensor, *, ridge: float, bias: bool
) -> Tensor:
    """Unchecked :func:`solve_consequents` (target already ``(..., )`` without channel)."""
    n_rules = memberships.shape[-1]
    y = target.reshape(-1)
    A, b, X = _normal_equations(phi, memberships, y, bias)
    # Across processes the normal equations are the sum of every rank's (differentiably: VarPro
    # solves them inside jacfwd); the design X stays each rank's own.
    sharded = world_size() > 1
    m = A.shape[-1]
    if sharded:  # one collective for both
        Ab = all_sum(torch.cat([A.reshape(-1), b.reshape(-1)]))
        A, b, X = Ab[: m * m].reshape(m, m), Ab[m * m :], None
    y = y.to(A.dtype)
    diag = torch.diagonal(A)
    dmax = diag.detach().max()
    if not bool(dmax > 0):  # no data at all: every column is dead
        return A.new_zeros(n_rules, m // n_rules)
    eps = torch.finfo(A.dtype).eps
    # Dead columns (a rule without membership mass) are scaled by their regressor's energy over
    # all rules, so the ridge pins their θ_j to 0 instead of dividing by ~0. "Dead" is judged
    # per regressor, never against another regressor's diagonal: φ mixes units (y-lags in Pa,
    # u-lags in V), and a comparison across columns would call the small-unit ones dead.
    per_rule = diag.reshape(n_rules, -1)
    total = per_rule.sum(0, keepdim=True).expand_as(per_rule)
    fallback = torch.where(total > 0, total, torch.ones_like(total))
    d = torch.sqrt(torch.where(per_rule > total * eps, per_rule, fallback)).reshape(-1)
    eye = torch.eye(m, dtype=A.dtype, device=A.device)
    M = A / (d[:, None] * d[None, :]) + ridge * eye
    L, info = torch.linalg.cholesky_ex(M)
    ok = bool(info == 0)
    if ok:
        ld = torch.diagonal(L).detach()
        rcond = (ld.min() / ld.max()) ** 2
        ok = bool(rcond > 100 * eps)
    if ok:
        z = torch.cholesky_solve((b / d)[:, None], L)[:, 0]
    else:
        warnings.warn(
            "the consequent normal equations are ill-conditioned or not positive definite "
            f"(n_rules={n_rules}, {m} unknowns); falling back to torch.linalg.lstsq. Consider a "
            "larger ridge, fewer rules, or wider memberships.",
            IllConditionedWarning,
            stacklevel=3,
        )
        driver = "gelsd" if A.device.type == "cpu" else None
        if sharded:  # no rank holds the whole design: the minimum-norm solution of the
            # (ridged, scaled) normal equations, the same on every rank
            z = torch.linalg.lstsq(M, (b / d)[:, None], driver=driver).solution[:, 0]
            return (z / d).reshape(n_rules, -1)
        if X is None:  # the rare fallback needs the design itself, whatever its size
            X = _design(phi, memberships, bias)
        Xs = X / d
        rhs = y
        if ridge > 0:
            Xs = torch.cat([Xs, (ridge**0.5) * eye], dim=0)
            rhs = torch.cat([y, y.new_zeros(m)])
        z = torch.linalg.lstsq(Xs, rhs[:, None], driver=driver).solution[:, 0]
    theta = z / d
    return theta.reshape(n_rules, -1)


class TSConsequent(nn.Module):
    """Local linear models y_l = θ_l · φ̃ blended by the memberships (eqs 12–13).

    Args:
        n_rules: number of rules n.
        n_regressors: regressor dimension p.
        bias: one constant term per rule (the paper has none).

    Attributes:
        theta: ``nn.Parameter`` of shape ``(n_rules, p + bias)``, initially 0; columns follow
            φ, then the constant.

    Shape:
        phi ``(batch, time, p)``, memberships ``(batch, time, n_rules)`` → ``(batch, time, 1)``.
    """

    def __init__(self, n_rules: int, n_regressors: int, *, bias: bool = False) -> None:
        super().__init__()
        for name, v in (("n_rules", n_rules), ("n_regressors", n_regressors)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        self.n_rules = n_rules
        self.n_regressors = n_regressors
        self.bias = bool(bias)
        self.theta = nn.Parameter(
            torch.zeros(n_rules, n_regressors + int(bias), dtype=torch.float64)
        )

    def local_outputs(self, phi: Tensor) -> Tensor:
        """Every rule's output y_l(k), ``(batch, time, n_rules)``."""
        theta = self.theta.to(phi.dtype)
        out = phi @ theta[:, : self.n_regressors].T
        return out + theta[:, self.n_regressors] if self.bias else out

    def forward(self, phi: Tensor, memberships: Tensor) -> Tensor:
        """Blended output ŷ(k) = Σ_l μ̄_l(k) y_l(k) (eq 13).

        Args:
            phi: regressors ``(batch, time, p)``.
            memberships: normalised memberships ``(batch, time, n_rules)``.

        Returns:
            Tensor ``(batch, time, 1)``.

        Raises:
            ValueError: wrong regressor or rule count.
        """
        if phi.shape[-1] != self.n_regressors or memberships.shape[-1] != self.n_rules:
            raise ValueError(
                f"expected phi (..., {self.n_regressors}) and memberships (..., {self.n_rules}), "
                f"got {tuple(phi.shape)} and {tuple(memberships.shape)}"
            )
        return (memberships * self.local_outputs(phi)).sum(-1, keepdim=True)

    @torch.no_grad()
    def load_solution(self, theta: Tensor) -> TSConsequent:
        """Copy a solved θ (e.g. from :func:`solve_consequents`) into the parameter.

        Raises:
            ValueError: wrong shape or non-finite values.
        """
        check_floating(theta, "theta")
        check_finite(theta, "theta")
        if tuple(theta.shape) != tuple(self.theta.shape):
            raise ValueError(
                f"theta must have shape {tuple(self.theta.shape)}, got {tuple(theta.shape)}"
            )
        self.theta.copy_(theta.detach().to(self.theta.dtype))
        return self

    def fit(
        self, phi: Tensor, memberships: Tensor, target: Tensor, *, ridge: float = DEFAULT_RIDGE
    ) -> TSConsequent:
        """Solve eq 20 for θ and load it; returns ``self``."""
        theta = solve_consequents(phi, memberships, target, ridge=ridge, bias=self.bias)
        return self.load_solution(theta)

    def extra_repr(self) -> str:
        return f"n_rules={self.n_rules}, n_regressors={self.n_regressors}, bias={self.bias}"
