"""Property tests (hypothesis) over random shapes, orders, dtypes, lags and rule counts.

Each property is an algebraic identity or a documented contract, so a counter-example is a bug:
GL linearity and the α = 0 identity, direct/FFT agreement, memberships that stay a partition of
unity far from every centre, the LS solution satisfying its (ridge-regularised) normal equations,
the shape contracts of ``forward``/``simulate``, and bit-identical save/load round trips.
"""

from __future__ import annotations

import io
import warnings

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from torchfuzzy import FractionalTSModel, GaussianScheduler, gl_difference, solve_consequents

DTYPES = st.sampled_from([torch.float32, torch.float64])
# float32 sums of ~100 terms of O(1) carry ~1e-5 relative error; float64 ~1e-13.
TOL = {torch.float32: 2e-4, torch.float64: 1e-10}
FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _randn(seed: int, *shape: int, dtype: torch.dtype) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, generator=g, dtype=torch.float64).to(dtype)


def _close(a: torch.Tensor, b: torch.Tensor, dtype: torch.dtype) -> None:
    a, b = a.detach(), b.detach()
    scale = max(float(a.abs().max()), float(b.abs().max()), 1.0)
    assert float((a - b).abs().max()) <= TOL[dtype] * scale


shapes = st.tuples(st.integers(1, 3), st.integers(1, 90), st.integers(1, 3))


# -- Grünwald–Letnikov ---------------------------------------------------------------------------
@FAST
@given(
    shape=shapes,
    alpha=st.floats(0.0, 1.5),
    a=st.floats(-3, 3),
    b=st.floats(-3, 3),
    dtype=DTYPES,
    method=st.sampled_from(["direct", "fft"]),
    seed=st.integers(0, 2**16),
)
def test_gl_difference_is_linear(shape, alpha, a, b, dtype, method, seed) -> None:
    x = _randn(seed, *shape, dtype=dtype)
    y = _randn(seed + 1, *shape, dtype=dtype)
    lhs = gl_difference(a * x + b * y, alpha, dim=1, method=method)
    rhs = a * gl_difference(x, alpha, dim=1, method=method) + b * gl_difference(
        y, alpha, dim=1, method=method
    )
    assert lhs.shape == x.shape and lhs.dtype == dtype
    _close(lhs, rhs, dtype)


@FAST
@given(shape=shapes, dtype=DTYPES, seed=st.integers(0, 2**16))
def test_gl_difference_of_order_zero_is_the_identity(shape, dtype, seed) -> None:
    x = _randn(seed, *shape, dtype=dtype)
    # The direct product multiplies by exact 0/1 weights: bit-identical.
    assert torch.equal(gl_difference(x, 0.0, dim=1, method="direct"), x)
    _close(gl_difference(x, 0.0, dim=1, method="fft"), x, dtype)


@FAST
@given(
    shape=st.tuples(st.integers(1, 2), st.integers(1, 400), st.integers(1, 2)),
    alpha=st.floats(0.0, 1.5),
    memory=st.one_of(st.none(), st.integers(1, 300)),
    dtype=DTYPES,
    seed=st.integers(0, 2**16),
)
def test_direct_and_fft_agree(shape, alpha, memory, dtype, seed) -> None:
    x = _randn(seed, *shape, dtype=dtype)
    direct = gl_difference(x, alpha, dim=1, memory=memory, method="direct")
    fft = gl_difference(x, alpha, dim=1, memory=memory, method="fft")
    _close(direct, fft, dtype)


# -- memberships ---------------------------------------------------------------------------------
@FAST
@given(
    n_rules=st.integers(1, 6),
    n_features=st.integers(1, 5),
    per_dimension=st.booleans(),
    scale=st.sampled_from([0.0, 1.0, 1e3, 1e6, 1e9]),
    dtype=DTYPES,
    seed=st.integers(0, 2**16),
)
def test_memberships_are_finite_and_sum_to_one(
    n_rules, n_features, per_dimension, scale, dtype, seed
) -> None:
    s = GaussianScheduler(n_rules, n_features, per_dimension_width=per_dimension)
    s.centers = _randn(seed, n_rules, n_features, dtype=torch.float64)
    shape = (n_rules, n_features) if per_dimension else (n_rules,)
    s.widths = 0.1 + _randn(seed + 1, *shape, dtype=torch.float64).abs()
    # Far-away samples: every unnormalised μ_l underflows to 0, the normalised ones may not.
    z = _randn(seed + 2, 2, 7, n_features, dtype=dtype) * (1.0 + scale)
    mu = s(z)
    assert mu.shape == (2, 7, n_rules) and mu.dtype == dtype
    assert bool(torch.isfinite(mu).all())
    assert bool((mu >= 0).all())
    _close(mu.sum(-1), torch.ones(2, 7, dtype=dtype), dtype)


@pytest.mark.parametrize(("dtype", "big"), [(torch.float32, 1e20), (torch.float64, 1e160)])
def test_memberships_stay_finite_when_the_squared_distance_overflows(dtype, big) -> None:
    s = GaussianScheduler(3, 2)
    s.centers = torch.tensor([[0.0, 0.0], [1.0, 1.0], [-1.0, 2.0]], dtype=torch.float64)
    mu = s(torch.tensor([[[big, -big]]], dtype=dtype))
    assert bool(torch.isfinite(mu).all())
    _close(mu.sum(-1), torch.ones(1, 1, dtype=dtype), dtype)


# -- least squares -------------------------------------------------------------------------------
@FAST
@given(
    batch=st.integers(1, 2),
    n_rules=st.integers(1, 4),
    p=st.integers(1, 4),
    extra=st.integers(0, 40),
    ridge=st.sampled_from([0.0, 1e-10, 1e-6, 1e-2]),
    bias=st.booleans(),
    seed=st.integers(0, 2**16),
)
def test_ls_solution_satisfies_the_normal_equations(
    batch, n_rules, p, extra, ridge, bias, seed
) -> None:
    q = p + int(bias)
    n = n_rules * q + 5 + extra  # per batch row; enough equations for full column rank
    phi = _randn(seed, batch, n, p, dtype=torch.float64)
    mu = torch.softmax(2.0 * _randn(seed + 1, batch, n, n_rules, dtype=torch.float64), -1)
    y = _randn(seed + 2, batch, n, 1, dtype=torch.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a well-posed random problem needs no fallback
        theta = solve_consequents(phi, mu, y, ridge=ridge, bias=bias)
    assert theta.shape == (n_rules, q)
    # The documented design X[k, l·q + j] = μ̄_l(k) φ̃_j(k) and the relative ridge
    # (XᵀX + ridge·diag(XᵀX)) θ = Xᵀy (consequent.py: D = diag(A)^½, θ = D⁻¹z).
    ph = phi.reshape(-1, p)
    if bias:
        ph = torch.cat([ph, torch.ones(ph.shape[0], 1, dtype=ph.dtype)], dim=1)
    X = (mu.reshape(-1, n_rules)[:, :, None] * ph[:, None, :]).reshape(ph.shape[0], -1)
    A, b = X.T @ X, X.T @ y.reshape(-1)
    lhs = (A + ridge * torch.diag(torch.diagonal(A))) @ theta.reshape(-1)
    scale = float(b.abs().max()) + float(A.abs().max()) * float(theta.abs().max())
    assert float((lhs - b).abs().max()) <= 1e-9 * scale


# -- the model -----------------------------------------------------------------------------------
orders = st.tuples(
    st.integers(1, 3),  # n_inputs
    st.integers(0, 3),  # na
    st.integers(1, 3),  # nb
    st.integers(0, 2),  # nk
    st.integers(1, 4),  # n_rules
    st.booleans(),  # bias
)


def _random_model(n_inputs, na, nb, nk, n_rules, bias, seed) -> FractionalTSModel:
    m = FractionalTSModel(n_inputs, na, nb, nk, alpha=0.4 + 0.001 * (seed % 100), bias=bias)
    d = m.n_antecedents
    # Small consequents keep the free run stable, so simulate returns for any horizon.
    theta = 0.1 * _randn(seed, n_rules, m.n_regressors + int(bias), dtype=torch.float64)
    m.set_rules(_randn(seed + 1, n_rules, d, dtype=torch.float64), 1.5, theta=theta)
    return m


@FAST
@given(
    orders=orders,
    batch=st.integers(1, 3),
    extra=st.integers(1, 40),
    horizon=st.integers(0, 50),
    warm=st.booleans(),
    dtype=DTYPES,
    seed=st.integers(0, 2**16),
)
def test_forward_and_simulate_shape_contracts(
    orders, batch, extra, horizon, warm, dtype, seed
) -> None:
    n_inputs, na, nb, nk, n_rules, bias = orders
    m = _random_model(n_inputs, na, nb, nk, n_rules, bias, seed)
    T = m.max_lag + extra
    u = _randn(seed + 2, batch, T, n_inputs, dtype=dtype)
    y = _randn(seed + 3, batch, T, 1, dtype=dtype)
    with torch.no_grad():
        y_hat = m(u, y)
        assert y_hat.shape == (batch, T - m.max_lag, 1) and y_hat.dtype == dtype
        assert bool(torch.isfinite(y_hat).all())
        u_f = _randn(seed + 4, batch, horizon, n_inputs, dtype=dtype)
        sim = m.simulate(u_f, y, u) if warm else m.simulate(u_f)
        assert sim.shape == (batch, horizon, 1) and sim.dtype == dtype
        assert bool(torch.isfinite(sim).all())
    if batch == 1 and n_inputs == 1:  # the bare (time,) edge is promoted
        assert m(u[0, :, 0], y[0, :, 0]).shape == (1, T - m.max_lag, 1)


@FAST
@given(orders=orders, dtype=DTYPES, seed=st.integers(0, 2**16))
def test_save_load_round_trip_is_bit_identical(orders, dtype, seed) -> None:
    m = _random_model(*orders, seed).to(dtype)
    u = _randn(seed + 2, 2, m.max_lag + 20, m.n_inputs, dtype=dtype)
    y = _randn(seed + 3, 2, m.max_lag + 20, 1, dtype=dtype)
    m.fit_standardization(u, y)
    buf = io.BytesIO()
    m.save(buf)
    buf.seek(0)
    m2 = FractionalTSModel.load(buf)
    s1, s2 = m.state_dict(), m2.state_dict()
    assert s1.keys() == s2.keys()
    for k in s1:
        assert s1[k].dtype == s2[k].dtype and torch.equal(s1[k], s2[k]), k
    assert m2.settings() == m.settings()
    with torch.no_grad():
        assert torch.equal(m(u, y), m2(u, y))
        assert torch.equal(m.simulate(u), m2.simulate(u))
    assert torch.equal(m.rules().a, m2.rules().a) and m.rules().alpha == m2.rules().alpha
