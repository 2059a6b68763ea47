"""Structure selection: the fast linear free run equals the model's own simulate, and the
search finds the orders, delay and α of a known fractional ARX on its held-out free run."""

from __future__ import annotations

import math

import pytest
import torch

from torchfuzzy import FractionalTSModel, Settings, identify
from torchfuzzy.identification.structure import (
    LinearFreeRun,
    alpha_grid,
    choose_structure,
    search_structure,
)

from .ident_helpers import fractional_arx


def _one_rule_model(u, y, na, nb, nk, alpha, t0):
    m = FractionalTSModel(1, na, nb, nk, alpha=alpha).double()
    m.fit_standardization(u[:, :t0], y[:, :t0])
    z = m.antecedent_samples(u[:, :t0], y[:, :t0]).reshape(-1, m.n_antecedents)
    m.set_rules(z.mean(0, keepdim=True), torch.ones(1, dtype=torch.float64))
    m.fit_consequents(u[:, :t0], y[:, :t0], ridge=1e-8)
    return m


@pytest.mark.parametrize(
    ("na", "nb", "nk", "alpha"), [(2, 2, 1, 0.7), (1, 3, 0, 0.3), (3, 1, 2, 0.9)]
)
def test_linear_free_run_equals_the_models_simulate(na, nb, nk, alpha):
    g = torch.Generator().manual_seed(3)
    u, y = fractional_arx(160, 0.6, (-0.4, 0.1), (0.5, 0.25))
    u, y = u[None, :, None], y[None, :, None]
    y = y + 0.05 * torch.randn(y.shape, generator=g, dtype=torch.float64)
    t0 = 120
    rmse = LinearFreeRun(u, y, alpha, t0).rmse(na, (nb,), (nk,))
    model = _one_rule_model(u, y, na, nb, nk, alpha, t0)
    with torch.no_grad():
        y_sim = model.simulate(u[:, t0:], y_init=y[:, :t0], u_init=u[:, :t0])
    assert rmse == pytest.approx(float((y[:, t0:] - y_sim).square().mean().sqrt()), rel=1e-9)


def _growing(n: int = 60) -> tuple[torch.Tensor, torch.Tensor]:
    """An unstable recording: its held-out tail leaves 100 × the training range."""
    t = torch.arange(n, dtype=torch.float64)
    y = 1.3**t
    return (torch.ones_like(y) + 0.01 * torch.sin(t))[None, :, None], (y / y.max())[None, :, None]


def test_a_diverging_candidate_scores_inf():
    u, y = _growing()
    assert math.isinf(LinearFreeRun(u, y, 0.02, 30).rmse(1, (1,), (1,)))


@pytest.mark.parametrize("alpha", [0.6, 0.7])
def test_search_recovers_a_known_fractional_arx(alpha):
    """α = 0.6 is a grid point: the true structure is found. 0.7 lies between two: the
    refinement finds α, with a structure that contains the true one."""
    u, y = fractional_arx(400, alpha, (-0.4, 0.1), (0.5, 0.25))
    u, y = u[None, :, None], y[None, :, None]
    best, tried = search_structure(u, y, 300, na=None, nb=None, nk=None,
                                   alphas=alpha_grid((0.0, 1.5)), max_order=4, max_delay=2)
    if alpha == 0.6:
        assert (best.na, best.nb, best.nk) == (2, (2,), (1,))
    assert best.na >= 2 and best.nb[0] >= 2 and best.nk in ((0,), (1,))
    assert best.alpha == pytest.approx(alpha, abs=0.01) and best.rmse < 1e-3
    assert len(tried) > 8 * 16 + 8 * 2


def test_fixed_settings_skip_the_search_and_auto_reports_it():
    u, y = fractional_arx(300, 0.6, (-0.4, 0.1), (0.5, 0.25))
    u, y = u[None, :, None], y[None, :, None]
    fixed = choose_structure(Settings(na=2, nb=2, nk=1, alpha0=0.5), u, y, 220)
    assert (fixed.na, fixed.nb, fixed.nk, fixed.alpha0, fixed.report) == (2, (2,), (1,), 0.5,
                                                                          None)
    auto = choose_structure(Settings(max_order=3, max_delay=1), u, y, 220)
    assert auto.report["candidates"] > 8 and auto.report["best"]["rmse"] < 1e-6
    assert len(auto.report["alpha_profile"]) > 8 and not auto.report["alpha_at_grid_end"]


def test_identify_with_auto_structure_fits_the_known_system():
    u, y = fractional_arx(400, 0.7, (-0.4, 0.1), (0.5, 0.25))
    model, history = identify(u, y, max_order=4, max_delay=2, progress=False)
    assert model.na >= 2 and model.nb[0] >= 2
    assert history.structure["best"]["na"] == model.na
    assert abs(float(model.alpha) - 0.7) < 0.01
    assert model.n_rules == 1  # a linear system: more rules do not pay on the held-out free run


def test_every_candidate_diverging_is_one_clear_error():
    u, y = _growing(80)
    with pytest.raises(ValueError, match=r"every one of the .* candidate structures diverges"):
        identify(u, y, na=1, nb=1, nk=1, alpha_bounds=(0.0, 0.05), progress=False)
