"""The simulation stage's windows: each window's free run carries the exact long memory of its
whole measured past (values and derivatives against ``free_run``), and ``sim_window="auto"``
leaves short recordings on the one-run path, bit for bit."""

from __future__ import annotations

import pytest
import torch
from torch.func import jacfwd

from torchfuzzy import FractionalTSModel, fractional_hammerstein, identify
from torchfuzzy.identification import simulation
from torchfuzzy.identification.run import TrainingData
from torchfuzzy.identification.simulation import (
    WindowedResidual,
    held_out_windows,
    window_free_run,
    window_starts,
)
from torchfuzzy.simulate import SimulationDivergedError, free_run

from .ident_helpers import SMALL, assert_same_state, small_data


def _model(na: int, nb: tuple[int, ...], nk: tuple[int, ...], seed: int = 0) -> FractionalTSModel:
    """Three rules with random centres, widths and θ on two inputs (their Δ^α scheduling too)."""
    g = torch.Generator().manual_seed(seed)
    m = FractionalTSModel(2, na, nb, nk, alpha=0.45).double()
    u = torch.randn(1, 300, 2, generator=g, dtype=torch.float64)
    y = torch.randn(1, 300, 1, generator=g, dtype=torch.float64)
    m.fit_standardization(u, y)
    m.set_rules(
        torch.randn(3, m.n_antecedents, generator=g, dtype=torch.float64),
        1.0 + torch.rand(3, generator=g, dtype=torch.float64),
    )
    with torch.no_grad():
        m.consequent.theta.copy_(0.2 * torch.randn(m.consequent.theta.shape, generator=g))
    return m


def _signals(batch: int, n: int, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(batch, n, 2, generator=g, dtype=torch.float64)
    return u, torch.cumsum(torch.randn(batch, n, 1, generator=g, dtype=torch.float64), 1) / 10


def _reference(model, u, y, windows, width):
    """Each window by free_run after its whole measured past, one at a time."""
    return torch.cat(
        [
            free_run(model, u[b : b + 1, t : t + width], y_init=y[b : b + 1, :t],
                     u_init=u[b : b + 1, :t])
            for b, t in windows
        ]
    )


@pytest.mark.parametrize(("na", "nb", "nk"), [(2, (2, 1), (1, 0)), (1, (3, 2), (2, 1))])
def test_a_window_carries_its_whole_measured_past(na, nb, nk):
    """The compact warm-up (a unit sample and per-window weights) gives free_run's values."""
    model = _model(na, nb, nk)
    u, y = _signals(2, 400)
    windows = [(0, model.max_lag), (1, 37), (0, 250), (1, 400 - 48)]
    torch.testing.assert_close(
        window_free_run(model, u, y, windows, 48), _reference(model, u, y, windows, 48),
        rtol=1e-11, atol=1e-12,
    )


def test_a_window_has_free_runs_derivatives():
    """jacfwd (what LM uses) with respect to α, the widths and θ, against free_run's."""
    model = _model(2, (2, 1), (1, 1), seed=4)
    u, y = _signals(1, 300, seed=5)
    windows, width = [(0, 3), (0, 120), (0, 260)], 40
    names = ["gl.raw_alpha", "scheduler.raw_widths", "consequent.theta"]
    params = {n: p.detach() for n, p in model.named_parameters() if n in names}

    def run(fn):
        def call(p):
            with torch.nn.utils.stateless._reparametrize_module(model, p):
                return fn(model, u, y, windows, width)

        return call

    windowed, reference = run(window_free_run), run(_reference)

    got, want = jacfwd(windowed)(params), jacfwd(reference)(params)
    for name in names:
        torch.testing.assert_close(got[name], want[name], rtol=1e-9, atol=1e-11)
    # reverse mode (the torch optimisers' solvers) too
    weights = torch.linspace(-1.0, 1.0, len(windows) * width, dtype=torch.float64)
    grads = []
    for fn in (window_free_run, _reference):
        model.zero_grad()
        (fn(model, u, y, windows, width).reshape(-1) * weights).sum().backward()
        grads.append([p.grad.clone() for n, p in model.named_parameters() if n in names])
    for g_win, g_ref in zip(*grads):
        torch.testing.assert_close(g_win, g_ref, rtol=1e-9, atol=1e-11)


def test_no_output_lags_and_divergence():
    model = _model(0, (2, 2), (1, 0))
    u, y = _signals(1, 200)
    windows = [(0, 10), (0, 150)]
    torch.testing.assert_close(
        window_free_run(model, u, y, windows, 30), _reference(model, u, y, windows, 30)
    )
    model.y_range.copy_(torch.tensor([-1e-6, 1e-6]))  # any output leaves 100 × this range
    with pytest.raises(SimulationDivergedError):
        window_free_run(model, u, y, windows, 30)
    assert torch.isinf(WindowedResidual(model)(u, y, windows, 30)).all()


def test_window_starts_cover_the_span_and_spread_a_cap():
    assert window_starts(5, 45, 10) == [5, 10, 15, 20, 25, 30, 35]
    assert window_starts(5, 47, 10) == [5, 10, 15, 20, 25, 30, 35, 37]
    assert window_starts(5, 12, 10) == [5]
    capped = window_starts(0, 1000, 10, most=5)
    assert capped == [0, 250, 495, 740, 990]  # the first and the last kept, evenly between


def test_auto_keeps_short_recordings_on_one_run_bit_for_bit():
    u, y = small_data()
    settings = {**SMALL, "rules": 2, "max_iter": 2, "sim_max_iter": 2}
    auto, _ = identify(u, y, **settings)
    one_run, _ = identify(u, y, **settings, sim_window=None)
    assert_same_state(auto, one_run)


def test_auto_fits_windows_and_scores_held_out_windows_on_long_data(monkeypatch):
    """Above AUTO_MIN_ROWS the stage's held-out cost is the windows over the held-out rows, and
    the stage fits at most AUTO_MAX_WINDOWS windows of AUTO_WIDTH steps."""
    monkeypatch.setattr(simulation, "AUTO_MIN_ROWS", 100)
    monkeypatch.setattr(simulation, "AUTO_WIDTH", 24)
    monkeypatch.setattr(simulation, "AUTO_MAX_WINDOWS", 3)
    u, y = small_data()
    calls = []
    real = simulation.window_free_run

    def spy(model, u, y, windows, width, **kw):
        calls.append((len(windows), width))
        return real(model, u, y, windows, width, **kw)

    monkeypatch.setattr(simulation, "window_free_run", spy)
    settings = {**SMALL, "rules": 2, "max_iter": 2, "sim_max_iter": 3}
    model, history = identify(u, y, **settings)
    assert calls and all(n <= 3 and width == 24 for n, width in calls)
    # The stage kept its best held-out iterate: the held-out windows' cost of the result.
    u_, y_ = model._check_io(u, y)
    rows = u_.shape[1] - model.max_lag
    data = TrainingData(u_, y_, round(rows * 0.75), model.max_lag)
    held, width = held_out_windows(data, 24, 3)
    with torch.no_grad():
        cost = float(WindowedResidual(model)(u_, y_, held, width).square().mean())
    best = min(r["holdout"] for r in history.records if r["stage"] == "simulation")
    assert cost == pytest.approx(best, rel=1e-9)


def test_held_out_windows_tile_each_tail():
    u, y = _signals(2, 200)
    data = TrainingData(u, y, (120, 100), max_lag=3, lengths=(200, 150))
    held, width = held_out_windows(data, 30, most=None)
    assert width == 30
    assert {b for b, _ in held} == {0, 1}
    for b, t in held:
        assert data.starts[b] <= t and t + width <= data.lengths[b]
    assert (0, 200 - 30) in held and (1, 150 - 30) in held


def test_on_long_data_the_rule_growth_scores_the_held_out_windows(monkeypatch):
    """Beyond AUTO_MIN_ROWS the free-run rule score is the held-out windows' MSE, each window
    after its whole measured past (free_run one at a time as the reference)."""
    from torchfuzzy.identification.rules import free_run_scorer

    u, y, _ = fractional_hammerstein(
        400, alpha=0.5, nonlinearity="tanh", excitation="steps", noise=0.01, seed=1
    )
    model = FractionalTSModel(1, 2, 2, 1, alpha=0.5).double()
    u, y = model._check_io(u, y)
    model.fit_standardization(u, y)
    z = model.antecedent_samples(u, y).reshape(-1, model.n_antecedents)
    model.set_rules(z[[50, 250]], torch.tensor([1.5, 2.0], dtype=torch.float64))
    data = TrainingData(u, y, 290, model.max_lag)
    monkeypatch.setattr(simulation, "AUTO_MIN_ROWS", 200)
    monkeypatch.setattr(simulation, "AUTO_WIDTH", 40)
    score = free_run_scorer(model, data, ridge=1e-8, stable_rules=False)
    centers, widths = model.scheduler.centers.detach(), model.scheduler.widths.detach()
    value = score(centers, widths)
    scratch = model  # the same rules, θ re-solved on the fitted rows as the scorer does
    scratch.fit_consequents(u[:, : data.starts[0]], y[:, : data.starts[0]], ridge=1e-8)
    held, width = held_out_windows(data, 40, simulation.AUTO_MAX_WINDOWS)
    with torch.no_grad():
        ref = _reference(scratch, u, y, held, width)
        targets = torch.cat([y[b : b + 1, t : t + width] for b, t in held])
    assert value == pytest.approx(float((targets - ref).square().mean()), rel=1e-9)
