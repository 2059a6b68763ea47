"""Tests of torchfuzzy.simulate: the free run behind FractionalTSModel.simulate.

Two independent oracles: a plain-Python fractional ARX recursion with its own GL sums, and a naive
loop that re-runs the one-step predictor on the simulated history at every step (every GL sum over
the whole past, O(k) per step, eq 10 in its difference form). Every block size must agree.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchfuzzy.model import FractionalTSModel, NotFittedError
from torchfuzzy.simulate import SimulationDivergedError, free_run

from .arx import F64, arx_model, signals


# -- oracles -------------------------------------------------------------------------------------
def _gl_w(alpha: float, n: int) -> list[float]:
    w = [1.0]
    for i in range(1, n):
        w.append(w[-1] * (i - 1 - alpha) / i)
    return w


def _reference_simulation(a, b, alpha, u, y_init, nk, memory=None):
    """Free run of y(k) = -Σ a_i Δy(k-i) + Σ_j Σ_l b_jl Δu_j(k-nk_j-l); u includes the warm-up.

    a: (na,), b: list per input of (nb_j,), u: (N, m) numpy, y_init: (T0,) numpy.
    """
    N, m = u.shape
    w = _gl_w(alpha, N)
    if memory is not None:
        w = [wi if i < memory else 0.0 for i, wi in enumerate(w)]
    du = np.array([[sum(w[i] * u[k - i, j] for i in range(k + 1)) for j in range(m)]
                   for k in range(N)])
    y = list(y_init)
    dy = [sum(w[i] * y[k - i] for i in range(k + 1)) for k in range(len(y))]
    for k in range(len(y_init), N):
        v = 0.0
        for i, ai in enumerate(a, start=1):
            v -= ai * (dy[k - i] if k - i >= 0 else 0.0)
        for j in range(m):
            for lag, bj in enumerate(b[j]):
                idx = k - nk[j] - lag
                v += bj * (du[idx, j] if idx >= 0 else 0.0)
        y.append(v)
        dy.append(sum(w[i] * y[k - i] for i in range(k + 1)))
    return np.array(y[len(y_init):])


def _naive_free_run(model: FractionalTSModel, u, y_init, u_init) -> torch.Tensor:
    """ŷ(k) = the one-step prediction from [y_init, ŷ(T0), …, ŷ(k-1)]: parallel = series-parallel
    fed with its own outputs. ``model(…)[:, -1]`` predicts sample k from samples < k only."""
    T0 = y_init.shape[1]
    u_all = torch.cat([u_init, u], dim=1)
    y_all = torch.cat([y_init, y_init.new_zeros(u.shape[0], u.shape[1], 1)], dim=1)
    for k in range(T0, u_all.shape[1]):
        y_k = model(u_all[:, : k + 1], y_all[:, : k + 1])[:, -1:]
        y_all = torch.cat([y_all[:, :k], y_k, y_all[:, k + 1 :]], dim=1)
    return y_all[:, T0:]


# -- fuzzy models with every kind of antecedent ----------------------------------------------
FUZZY = {
    "siso": {"n_inputs": 1, "na": 3, "nb": 3},
    "miso_subset": {"n_inputs": 2, "na": 2, "nb": (2, 1), "nk": (0, 2), "bias": True,
                    "per_dimension_width": True, "antecedent": [4, 0, 2], "memory": 9, "h": 0.5},
    "y_lags_only": {"n_inputs": 1, "na": 2, "nb": 2, "antecedent": [1, 0]},
    "u_lags_only": {"n_inputs": 1, "na": 2, "nb": 2, "antecedent": [3, 2],
                    "per_dimension_width": True},
    "no_output_lags": {"n_inputs": 1, "na": 0, "nb": 3, "nk": 0},
    "poly_features": {"n_inputs": 1, "na": 2, "nb": 2, "input_features": "poly",
                      "feature_degree": 3},
    "partition_miso": {"n_inputs": 2, "na": 2, "nb": (2, 1), "nk": (0, 2),
                       "input_features": "partition", "feature_sets": 2, "antecedent": [0, 3]},
    "products": {"n_inputs": 1, "na": 3, "nb": 2, "output_products": True},
    "products_miso": {"n_inputs": 2, "na": 2, "nb": (2, 1), "nk": (0, 2), "bias": True,
                      "output_products": True, "antecedent": [1, 3], "memory": 9},
    "products_one_lag": {"n_inputs": 1, "na": 1, "nb": 2, "output_products": True,
                         "input_features": "poly", "feature_degree": 2},
}


def _fuzzy_model(config: str, n_rules: int = 4, seed: int = 0) -> FractionalTSModel:
    g = torch.Generator().manual_seed(seed)
    model = FractionalTSModel(**FUZZY[config], alpha=0.7)
    d = model.n_antecedents
    width_shape = (n_rules, d) if model.per_dimension_width else (n_rules,)
    model.set_rules(torch.randn(n_rules, d, generator=g, dtype=F64),
                    torch.rand(width_shape, generator=g, dtype=F64) + 0.7)
    with torch.no_grad():
        model.consequent.theta.normal_(0.0, 0.2, generator=g)
    model.fit_standardization(*signals(2, 80, model.n_inputs, seed=seed + 1))
    return model


@pytest.mark.parametrize("config", list(FUZZY))
@pytest.mark.parametrize("warm_up", ["measured", "rest"])
def test_blockwise_free_run_equals_the_naive_loop(config: str, warm_up: str) -> None:
    model = _fuzzy_model(config)
    u, y = signals(2, 80, model.n_inputs, seed=3)
    T0 = model.max_lag + 3 if warm_up == "measured" else model.max_lag
    y_init, u_init = y[:, :T0], u[:, :T0]
    if warm_up == "rest":
        y_init, u_init = torch.zeros_like(y_init), torch.zeros_like(u_init)
    with torch.no_grad():
        expected = _naive_free_run(model, u[:, T0:], y_init, u_init)
        for block_size in (1, 2, 5, 32, None, 200):  # 200: one block
            got = free_run(model, u[:, T0:], y_init=y_init, u_init=u_init, block_size=block_size)
            torch.testing.assert_close(got, expected, rtol=0, atol=1e-12,
                                       msg=lambda m, bs=block_size: f"block_size={bs}: {m}")


@pytest.mark.parametrize(("na", "block_size", "n_total"), [(5, 1, 80), (5, 2, 79), (4, 1, 80)])
def test_blocks_shorter_than_na_keep_the_warm_up_clear_of_the_fft_wrap(
    na: int, block_size: int, n_total: int
) -> None:
    # n_total + block_size = 81 is 5-smooth, so the FFT is as short as the blocks allow; the
    # warm-up's last na differences must still come out exact.
    a = [0.3 * (-0.5) ** i for i in range(na)]
    model = arx_model(2, a, [[0.4, 0.2]], alpha=0.6)
    u, y = signals(1, n_total, 1, seed=21)
    T0 = na + 1
    sim = free_run(model, u[:, T0:], y_init=y[:, :T0], u_init=u[:, :T0], block_size=block_size)
    ref = _reference_simulation(a, [[0.4, 0.2]], 0.6, u[0].numpy(), y[0, :T0, 0].numpy(), [1])
    np.testing.assert_allclose(sim[0, :, 0].detach().numpy(), ref, rtol=0, atol=1e-10)


def test_simulate_runs_free_run_and_free_run_is_keyword_only() -> None:
    model = _fuzzy_model("miso_subset")
    u, y = signals(2, 50, 2, seed=4)
    T0 = 6
    expected = model.simulate(u[:, T0:], y[:, :T0], u[:, :T0], block_size=7)
    got = free_run(model, u[:, T0:], y_init=y[:, :T0], u_init=u[:, :T0], block_size=7)
    assert torch.equal(got, expected)
    assert free_run(model, u[:, :0], y_init=y[:, :T0], u_init=u[:, :T0]).shape == (2, 0, 1)
    with pytest.raises(TypeError):
        free_run(model, u[:, T0:], y[:, :T0], u[:, :T0])  # type: ignore[misc]
    with pytest.raises(NotFittedError):
        free_run(FractionalTSModel(2, 2, (2, 1)), u, y_init=y[:, :T0], u_init=u[:, :T0])


# -- a fuzzy model whose rules share one fractional ARX is that ARX ------------------------------
@pytest.mark.parametrize("n_rules", [1, 4])
@pytest.mark.parametrize("warm_up", [True, False])
def test_simulation_reproduces_fractional_arx(n_rules: int, warm_up: bool) -> None:
    a, b, alpha = [-0.5, 0.2, 0.1], [[0.4, 0.2, -0.1]], 0.6
    model = arx_model(n_rules, a, b, alpha=alpha, seed=n_rules)
    u, y = signals(1, 120, 1, seed=5)
    model.fit_standardization(u, y)
    T0 = 10 if warm_up else 0
    # Small blocks exercise the far-past FFT and the in-block sums many times.
    kwargs = {"y_init": y[:, :T0], "u_init": u[:, :T0]} if warm_up else {}
    sim = model.simulate(u[:, T0:], block_size=7, **kwargs)[0, :, 0]
    ref = _reference_simulation(a, b, alpha, u[0].numpy(), y[0, :T0, 0].numpy(), [1])
    np.testing.assert_allclose(sim.detach().numpy(), ref, rtol=0, atol=1e-10)


def test_simulation_with_a_short_memory_window() -> None:
    a, b, alpha = [-0.5, 0.2], [[0.4, 0.2]], 0.6
    model = arx_model(2, a, b, alpha=alpha, memory=5)
    u, y = signals(1, 50, 1, seed=17)
    sim = model.simulate(u[:, 4:], y[:, :4], u[:, :4], block_size=6)[0, :, 0]
    ref = _reference_simulation(a, b, alpha, u[0].numpy(), y[0, :4, 0].numpy(), [1], memory=5)
    np.testing.assert_allclose(sim.detach().numpy(), ref, rtol=0, atol=1e-10)


def test_simulation_reproduces_miso_fractional_arx_batched() -> None:
    a, b, alpha = [0.3, -0.2], [[0.5, 0.1], [0.0, -0.3, 0.2]], 0.8
    model = arx_model(3, a, b, n_inputs=2, nk=[1, 2], alpha=alpha)
    u, y = signals(2, 60, 2, seed=6)
    y = y[..., :1]
    T0 = model.max_lag + 2
    sim = model.simulate(u[:, T0:], y[:, :T0], u[:, :T0])
    for e in range(2):
        ref = _reference_simulation(a, b, alpha, u[e].numpy(), y[e, :T0, 0].numpy(), [1, 2])
        np.testing.assert_allclose(sim[e, :, 0].detach().numpy(), ref, rtol=0, atol=1e-10)


def test_first_simulated_step_equals_one_step_prediction() -> None:
    model = FractionalTSModel(1, 3, 3, alpha=0.7)
    g = torch.Generator().manual_seed(7)
    model.set_rules(torch.randn(5, 6, generator=g, dtype=F64),
                    torch.rand(5, generator=g, dtype=F64) + 0.5)
    with torch.no_grad():
        model.consequent.theta.normal_(0.0, 0.2, generator=g)
    u, y = signals(2, 30, 1, seed=8)
    model.fit_standardization(u, y)
    pred = model(u, y)  # pred[:, t] predicts y[:, max_lag + t]
    T0 = 20
    sim = model.simulate(u[:, T0:], y[:, :T0], u[:, :T0])
    torch.testing.assert_close(sim[:, 0], pred[:, T0 - model.max_lag], rtol=1e-12, atol=1e-12)


# -- gradients -----------------------------------------------------------------------------------
@pytest.mark.parametrize("per_dimension_width", [False, True])
def test_gradcheck_wrt_data_alpha_widths_centres_theta(per_dimension_width: bool) -> None:
    model = FractionalTSModel(1, 2, 2, alpha=0.6, learn_centers=True, bias=True,
                              per_dimension_width=per_dimension_width, antecedent=[3, 0, 1])
    g = torch.Generator().manual_seed(11)
    widths = torch.tensor([1.0, 2.0], dtype=F64)
    model.set_rules(torch.randn(2, 3, generator=g, dtype=F64), widths)
    with torch.no_grad():
        model.consequent.theta.normal_(0.0, 0.3, generator=g)
    u0, y0 = signals(1, 14, 1, seed=12)
    model.fit_standardization(u0, y0)

    class FreeRun(torch.nn.Module):
        def __init__(self, m: FractionalTSModel) -> None:
            super().__init__()
            self.m = m

        def forward(self, u, y_init, u_init):
            return free_run(self.m, u, y_init=y_init, u_init=u_init, block_size=3)

    sim = FreeRun(model)

    def f(u, y_init, u_init, raw_alpha, raw_widths, centers, theta):
        params = {"m.gl.raw_alpha": raw_alpha, "m.scheduler.raw_widths": raw_widths,
                  "m.scheduler.centers_param": centers, "m.consequent.theta": theta}
        return torch.func.functional_call(sim, params, (u, y_init, u_init))

    inputs = tuple(t.detach().clone().requires_grad_(True) for t in (
        u0[:, 4:], y0[:, :4], u0[:, :4], model.gl.raw_alpha, model.scheduler.raw_widths,
        model.scheduler.centers, model.consequent.theta))
    assert torch.autograd.gradcheck(f, inputs)


def test_loss_gradient_in_alpha_matches_central_difference() -> None:
    model = arx_model(3, [-0.4, 0.2], [[0.5, 0.3]], alpha=0.7)
    u, _ = signals(1, 40, 1, seed=13)
    loss = model.simulate(u, block_size=8).square().sum()
    loss.backward()
    grad = model.gl.raw_alpha.grad.item()
    eps = 1e-6
    raw = model.gl.raw_alpha.detach().clone()
    with torch.no_grad():
        model.gl.raw_alpha.copy_(raw + eps)
        lp = model.simulate(u).square().sum().item()
        model.gl.raw_alpha.copy_(raw - eps)
        lm = model.simulate(u).square().sum().item()
    assert math.isfinite(grad)
    assert grad == pytest.approx((lp - lm) / (2 * eps), rel=1e-6)


# -- divergence ------------------------------------------------------------------------------------
def _unstable_model() -> tuple[FractionalTSModel, torch.Tensor]:
    model = arx_model(2, [-2.5], [[1.0]], alpha=0.5)
    u, y = signals(1, 50, 1, seed=16)
    model.fit_standardization(u, y)
    return model, u


def _first_outside_the_bound(model: FractionalTSModel, free: torch.Tensor) -> int:
    lo, hi = model.y_range.tolist()
    return int(((free - 0.5 * (lo + hi)).abs() > 100.0 * 0.5 * (hi - lo)).nonzero()[0, 0])


def test_divergence_beyond_the_bound_is_reported_with_its_step() -> None:
    model, u = _unstable_model()
    free = model.simulate(u[:, :30], divergence_factor=None)[0, :, 0]  # finite, but exploding
    first = _first_outside_the_bound(model, free)
    with pytest.raises(SimulationDivergedError, match=f"step {first} of experiment 0") as info:
        model.simulate(u, block_size=8)
    assert info.value.step == first and info.value.experiment == 0
    lo, hi = model.y_range.tolist()
    assert info.value.bound == pytest.approx(100.0 * 0.5 * (hi - lo))
    # Block sizes change the rounding of the FFT sums, not the reported value beyond it.
    assert info.value.value == pytest.approx(free[first].item(), rel=1e-12)


def test_divergence_names_the_experiment_and_check_false_skips_the_test() -> None:
    model, u = _unstable_model()
    u = torch.cat([torch.zeros_like(u), u])  # experiment 0 stays at rest; experiment 1 explodes
    y0, u0 = torch.zeros(2, 1, 1, dtype=F64), torch.zeros(2, 1, 1, dtype=F64)
    free = free_run(model, u[:, :30], y_init=y0, u_init=u0, divergence_factor=None)
    unchecked = free_run(model, u[:, :30], y_init=y0, u_init=u0, check=False)
    assert torch.equal(unchecked, free)  # no test, same numbers
    first = _first_outside_the_bound(model, free[1, :, 0])
    with pytest.raises(SimulationDivergedError) as info:
        free_run(model, u[:, :30], y_init=y0, u_init=u0, block_size=4)
    assert (info.value.step, info.value.experiment) == (first, 1)


def test_non_finite_divergence_is_reported() -> None:
    model, _ = _unstable_model()
    u = torch.randn(2, 2000, 1, dtype=F64)
    u[0] = 0.0  # experiment 0 stays at rest; experiment 1 explodes
    with pytest.raises(SimulationDivergedError, match="non-finite") as info:
        model.simulate(u, divergence_factor=None)
    assert info.value.experiment == 1
    assert 0 < info.value.step < 2000
    assert math.isinf(info.value.bound)
