"""The Grünwald–Letnikov weights and difference against analytic and brute-force oracles."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchfuzzy import gl_difference, gl_weights
from torchfuzzy.functional import _linear_recursion, _next_fast_len, _series_inverse

ALPHAS = [0.05, 0.3, 0.6, 1.0, 1.25, 1.49]


def brute_force(x: np.ndarray, alpha: float, memory: int | None = None, h: float = 1.0):
    """The plain O(T²) sum of SPEC §1, with weights from the Gamma-function formula."""
    T = len(x)
    n = T if memory is None else min(memory, T)
    w = np.asarray(gl_weights(alpha, n), dtype=np.float64)
    y = np.empty(T)
    for k in range(T):
        m = min(k + 1, n)
        y[k] = np.dot(w[:m], x[k::-1][:m])
    return y * h ** (-alpha)


@pytest.mark.parametrize("alpha", [0.05, 0.3, 0.6, 1.25, 1.49])
def test_weights_match_gamma_formula(alpha):
    # w_i = Γ(i - α) / (Γ(-α) Γ(i + 1)), SPEC §1 (α not an integer).
    w = gl_weights(alpha, 60)
    sign_g = math.copysign(1.0, math.gamma(-alpha))
    lg_minus_alpha = math.lgamma(-alpha) if alpha < 1 else math.log(abs(math.gamma(-alpha)))
    for i in range(1, 60):
        lg = math.lgamma(i - alpha) - lg_minus_alpha - math.lgamma(i + 1)
        # Γ(i - α) < 0 only for i = 1 when 1 < α < 2.
        sign = sign_g * (math.copysign(1.0, math.gamma(i - alpha)) if i - alpha < 1 else 1.0)
        assert w[i].item() == pytest.approx(sign * math.exp(lg), rel=1e-12, abs=1e-300)
    assert w[0].item() == 1.0


def test_weights_integer_orders_and_sum():
    assert gl_weights(1.0, 5).tolist() == [1.0, -1.0, 0.0, 0.0, 0.0]
    assert gl_weights(0.0, 4).tolist() == [1.0, 0.0, 0.0, 0.0]
    # Σ_{i<n} w_i(α) = Γ(n - α) / (Γ(1 - α) Γ(n)) ~ n^(-α) / Γ(1 - α) → 0 for α > 0.
    for alpha in (0.3, 0.9, 1.4):
        sums = [gl_weights(alpha, n).sum().item() for n in (10, 1000, 200_000)]
        for n, partial in zip((10, 1000, 200_000), sums):
            closed = math.exp(math.lgamma(n - alpha) - math.lgamma(n)) / math.gamma(1 - alpha)
            assert partial == pytest.approx(closed, rel=1e-9)
        assert abs(sums[2]) < abs(sums[1]) < abs(sums[0])


def test_weights_shape_dtype_and_grad():
    alpha = torch.tensor([0.2, 0.7], dtype=torch.float32, requires_grad=True)
    w = gl_weights(alpha, 10)
    assert w.shape == (2, 10) and w.dtype == torch.float32
    w.sum().backward()
    assert alpha.grad is not None and torch.isfinite(alpha.grad).all()
    assert gl_weights(0.5, 0).shape == (0,)
    assert torch.autograd.gradcheck(
        lambda a: gl_weights(a, 40), torch.tensor(0.63, dtype=torch.float64, requires_grad=True)
    )
    # The cumulative product stays differentiable exactly at an integer order (a zero factor).
    assert torch.autograd.gradcheck(
        lambda a: gl_weights(a, 8), torch.tensor(1.0, dtype=torch.float64, requires_grad=True)
    )


@pytest.mark.parametrize("T", [1, 2, 127, 128, 129, 1000, 10_000])
@pytest.mark.parametrize("method", ["direct", "fft"])
def test_agrees_with_brute_force(T, method):
    rng = np.random.default_rng(T)
    x = rng.standard_normal(T)
    alphas = ALPHAS if T <= 1000 else [0.3, 0.6, 1.49]
    for alpha in alphas:
        ref = brute_force(x, alpha)
        out = gl_difference(torch.from_numpy(x), alpha, method=method).numpy()
        err = np.max(np.abs(out - ref)) / np.max(np.abs(ref))
        assert err <= 1e-12, (alpha, err)


@pytest.mark.parametrize("method", ["auto", "direct", "fft"])
def test_alpha_one_is_backward_difference_and_zero_identity(method):
    x = torch.randn(3, 500, dtype=torch.float64)
    expected = x - torch.nn.functional.pad(x, (1, 0))[..., :-1]
    torch.testing.assert_close(gl_difference(x, 1.0, method=method), expected, rtol=0, atol=1e-12)
    torch.testing.assert_close(gl_difference(x, 0.0, method=method), x, rtol=0, atol=1e-12)


@pytest.mark.parametrize("alpha", [0.3, 0.6, 1.3])
@pytest.mark.parametrize("method", ["direct", "fft"])
def test_constant_signal_closed_form(alpha, method):
    # For x ≡ 1: Δ^α x(k) = Σ_{i<=k} w_i = Γ(k + 1 - α) / (Γ(1 - α) Γ(k + 1)).
    T = 3000
    out = gl_difference(torch.ones(T, dtype=torch.float64), alpha, method=method)
    k = np.arange(T)
    lg = np.array([math.lgamma(kk + 1 - alpha) - math.lgamma(kk + 1) for kk in k])
    sign = np.where(k + 1 - alpha < 0, -1.0, 1.0)  # Γ(1 - α) < 0 for 1 < α < 2
    expected = sign * np.exp(lg) / math.gamma(1 - alpha)
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-11, atol=1e-14)


@pytest.mark.parametrize("method", ["direct", "fft"])
def test_memory_window_and_sampling_time(method):
    x = np.random.default_rng(0).standard_normal(700)
    for memory in (1, 5, 128, 300, 5000):
        ref = brute_force(x, 0.7, memory=memory, h=0.01)
        out = gl_difference(torch.from_numpy(x), 0.7, memory=memory, h=0.01, method=method)
        np.testing.assert_allclose(out.numpy(), ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_linear_not_circular():
    # An impulse at the last sample must not wrap around to the start (the circular-FFT bug).
    x = torch.zeros(1000, dtype=torch.float64)
    x[-1] = 1.0
    out = gl_difference(x, 0.6, method="fft")
    # A circular convolution would put w_1 = -0.6, w_2, … on the first samples.
    assert out[:-1].abs().max().item() < 1e-14
    assert out[-1].item() == pytest.approx(1.0, abs=1e-14)


def test_dim_batch_and_per_channel_alpha(dtype, device):
    x = torch.randn(4, 300, 3, dtype=dtype, device=device)
    alpha = torch.tensor([0.2, 0.8, 1.3], dtype=dtype, device=device)
    for method in ("direct", "fft"):
        out = gl_difference(x, alpha, dim=1, method=method)
        assert out.shape == x.shape and out.dtype == dtype and out.device == x.device
        for c in range(3):
            ref = gl_difference(x[:, :, c], float(alpha[c]), dim=-1, method="fft")
            tol = 1e-4 if dtype == torch.float32 else 1e-11
            torch.testing.assert_close(out[:, :, c], ref, rtol=tol, atol=tol)


@pytest.mark.parametrize("method", ["direct", "fft"])
@pytest.mark.parametrize("T", [20, 300])
def test_gradcheck_alpha_and_x(method, T):
    x = torch.randn(2, T, dtype=torch.float64, requires_grad=True)
    alpha = torch.tensor(0.65, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda a, xx: gl_difference(xx, a, method=method), (alpha, x), atol=1e-8
    )


def test_auto_matches_both_methods():
    x = torch.randn(2, 20_000, dtype=torch.float64)
    for memory in (None, 64):
        ref = gl_difference(x, 0.5, memory=memory, method="fft")
        torch.testing.assert_close(gl_difference(x, 0.5, memory=memory), ref, rtol=0, atol=1e-11)
        direct = gl_difference(x, 0.5, memory=memory, method="direct")
        torch.testing.assert_close(direct, ref, rtol=0, atol=1e-11)


def test_long_sequence_fft_is_finite_and_exact():
    T = 1_000_000
    x = torch.randn(T, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    out = gl_difference(x, 0.6, method="fft")
    assert torch.isfinite(out).all()
    head = gl_difference(x[:10_000], 0.6, method="direct")
    err = (out[:10_000] - head).abs().max() / head.abs().max()
    assert err <= 1e-12


def test_next_fast_len():
    for n in [1, 2, 3, 7, 11, 97, 1000, 1999, 2**20 + 1]:
        m = _next_fast_len(n)
        assert m >= n
        r = m
        for p in (2, 3, 5):
            while r % p == 0:
                r //= p
        assert r == 1
        # No 5-smooth number lies in [n, m).
        for k in range(n, m):
            r = k
            for p in (2, 3, 5):
                while r % p == 0:
                    r //= p
            assert r != 1


class TestBadInput:
    def test_nan_and_inf_are_located(self):
        x = torch.zeros(2, 50, dtype=torch.float64)
        x[1, 17] = float("nan")
        with pytest.raises(ValueError, match=r"x contains 1 non-finite.*index \(1, 17\)"):
            gl_difference(x, 0.5)
        x[1, 17] = float("inf")
        with pytest.raises(ValueError, match="non-finite"):
            gl_difference(x, 0.5)

    def test_non_float_inputs(self):
        with pytest.raises(TypeError, match="floating-point"):
            gl_difference(torch.arange(10), 0.5)
        with pytest.raises(TypeError, match="floating-point"):
            gl_difference(torch.zeros(10, dtype=torch.complex128), 0.5)
        with pytest.raises(TypeError, match=r"torch\.Tensor"):
            gl_difference([1.0, 2.0], 0.5)
        with pytest.raises(TypeError, match="alpha"):
            gl_difference(torch.zeros(10), "0.5")
        with pytest.raises(TypeError, match="alpha"):
            gl_difference(torch.zeros(10), torch.tensor(1))

    def test_bad_alpha(self):
        with pytest.raises(ValueError, match="alpha must be >= 0"):
            gl_difference(torch.zeros(10), -0.1)
        with pytest.raises(ValueError, match="alpha must be finite"):
            gl_difference(torch.zeros(10), float("nan"))
        with pytest.raises(ValueError, match="does not broadcast"):
            gl_difference(torch.zeros(3, 10), torch.tensor([0.1, 0.2]))

    def test_bad_options(self):
        x = torch.zeros(10)
        with pytest.raises(ValueError, match=r"unknown method 'spline'.*'auto', 'direct', 'fft'"):
            gl_difference(x, 0.5, method="spline")
        with pytest.raises(ValueError, match="h"):
            gl_difference(x, 0.5, h=0.0)
        with pytest.raises(ValueError, match="memory"):
            gl_difference(x, 0.5, memory=0)
        with pytest.raises(ValueError, match="dim"):
            gl_difference(x, 0.5, dim=2)
        with pytest.raises(ValueError, match="n must be >= 0"):
            gl_weights(0.5, -1)
        with pytest.raises(TypeError, match="n must be an int"):
            gl_weights(0.5, 2.0)


# -- the linear free run by FFT (issue 12: the structure search without O(N²) matrices) --------
def test_series_inverse_of_one_minus_az_is_the_geometric_series():
    a = torch.tensor([1.0, -0.9], dtype=torch.float64)
    h = _series_inverse(torch.nn.functional.pad(a, (0, 998)), 1000)
    # FFT products carry an absolute error of ~eps · ‖h‖₁, not a relative one per coefficient
    torch.testing.assert_close(h, 0.9 ** torch.arange(1000, dtype=torch.float64), rtol=1e-12,
                               atol=1e-14)


def test_linear_recursion_of_order_one_is_the_closed_form():
    # x(k) = a x(k-1) + c: from x(t0-1) = x0, x(t0+i) = a^(i+1) x0 + c (1 - a^(i+1)) / (1 - a)
    a, c0, x0, L = 0.8, 0.3, 2.0, 300
    g = torch.zeros(500, dtype=torch.float64)
    g[1] = a
    past = torch.tensor([[5.0, -1.0, x0]], dtype=torch.float64)
    x = _linear_recursion(g, torch.full((1, L), c0, dtype=torch.float64), past)
    p = a ** torch.arange(1, L + 1, dtype=torch.float64)
    torch.testing.assert_close(x[0], p * x0 + c0 * (1 - p) / (1 - a), rtol=1e-12, atol=1e-14)


def _dense_linear_recursion(g, c, past):
    """The O(L²) lower-triangular Toeplitz solve the FFT form replaces."""
    t0, L = past.shape[-1], c.shape[-1]
    lag = torch.arange(t0, t0 + L)[:, None] - torch.arange(t0 + L)[None, :]
    G = torch.where(lag > 0, g[lag.clamp(0, t0 + L - 1)], g.new_zeros(()))
    rhs = (c + past @ G[:, :t0].T).T
    eye = torch.eye(L, dtype=g.dtype)
    return torch.linalg.solve_triangular(eye - G[:, t0:], rhs, upper=False).T


@pytest.mark.parametrize("alpha,theta", [(0.5, [0.3, -0.1]), (0.9, [0.6, 0.2]),
                                         (1e-6, [0.9]), (0.3, [1.2, -0.5, 0.1])])
def test_linear_recursion_matches_the_triangular_solve(alpha, theta):
    T, t0 = 1500, 1000
    w = gl_weights(alpha, T + 1)
    g = torch.zeros(T + 1, dtype=torch.float64)
    for i, th in enumerate(theta, 1):  # g(d) = Σ_i θ_i w_{d-i}: a fractional ARX's feedback
        g[i:] += th * w[: T + 1 - i]
    gen = torch.Generator().manual_seed(3)
    c = torch.randn(2, T - t0, generator=gen, dtype=torch.float64)
    past = torch.randn(2, t0, generator=gen, dtype=torch.float64)
    want = _dense_linear_recursion(g, c, past)
    got = _linear_recursion(g, c, past)
    assert float((got - want).abs().max() / want.abs().max()) <= 1e-10
