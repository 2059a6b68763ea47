"""α's standard error (torchfuzzy.identification.uncertainty).

The oracle is the output-error covariance σ² (ΨᵀΨ)⁻¹ computed without the package: the free run of
a fractional ARX by the plain-Python recursion of test_simulate (its own GL sums), Ψ by central
differences of it in α and every θ, in numpy.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchfuzzy as tf
from torchfuzzy.identification import simulation
from torchfuzzy.model import FractionalTSModel, NotFittedError

from .arx import F64, arx_model
from .test_simulate import _reference_simulation

A, B, ALPHA = [-0.3], [[0.8, 0.4]], 0.6


def _data(n: int, seed: int = 0, noise: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """White u and the free run of the ARX (A, B, ALPHA) from rest, plus white output noise."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, 1))
    y0 = _reference_simulation(A, B, ALPHA, u, np.zeros(0), [1])
    return u, y0 + noise * rng.standard_normal(n)


def _oracle_se(u: np.ndarray, y: np.ndarray, a, b, alpha: float, k0: int) -> float:
    """σ̂ √[(ΨᵀΨ)⁻¹]_αα of the free run after the first k0 measured samples."""
    p0 = np.array([alpha, *a, *b[0]])

    def run(p: np.ndarray) -> np.ndarray:
        return _reference_simulation(list(p[1:2]), [list(p[2:])], p[0], u, y[:k0], [1])

    e = y[k0:] - run(p0)
    h = 1e-6
    psi = np.column_stack([
        (run(p0 + h * d) - run(p0 - h * d)) / (2 * h) for d in np.eye(len(p0))
    ])
    sigma2 = e @ e / (len(e) - len(p0))
    return math.sqrt(sigma2 * np.linalg.inv(psi.T @ psi)[0, 0])


def test_the_standard_error_is_the_output_error_covariance():
    u, y = _data(160)
    # near the truth, not at it: the formula holds at any point
    a, b, alpha = [-0.25], [[0.85, 0.35]], 0.55
    model = arx_model(1, a, b, alpha=alpha)
    got = tf.alpha_uncertainty(model, torch.from_numpy(u), torch.from_numpy(y))
    want = _oracle_se(u, y, a, b, alpha, model.max_lag)
    assert got.reason is None
    assert got.se == pytest.approx(want, rel=1e-5)
    assert got.alpha == pytest.approx(alpha)
    assert got.n_rows == 160 - model.max_lag
    assert got.n_parameters == 4  # α and θ: one rule's width moves nothing
    lo, hi = got.ci95
    assert lo == pytest.approx(alpha - 1.959964 * want, rel=1e-5)
    assert hi == pytest.approx(alpha + 1.959964 * want, rel=1e-5)


def test_it_works_in_the_users_units_around_the_operating_point():
    """Shifting the data and the model's operating point alike changes nothing."""
    u, y = _data(160)
    model = arx_model(1, A, B, alpha=ALPHA)
    base = tf.alpha_uncertainty(model, torch.from_numpy(u), torch.from_numpy(y))
    model.set_operating_point(torch.tensor([5.0], dtype=F64), torch.tensor([40.0], dtype=F64))
    shifted = tf.alpha_uncertainty(model, torch.from_numpy(u + 5.0), torch.from_numpy(y + 40.0))
    assert shifted.se == pytest.approx(base.se, rel=1e-9)
    assert shifted.rms == pytest.approx(base.rms, rel=1e-9)


def test_identify_reports_it_on_its_training_data():
    u, y, _ = tf.fractional_hammerstein(400, alpha=0.5, nonlinearity="identity",
                                        excitation="filtered_noise", seed=2)
    u, y = u + 3.0, y + 20.0  # the fit runs around the training means
    model, history = tf.identify(u, y, na=2, nb=2, nk=1, rules=1, input_features="none",
                                 output_products=False, input_products=False, max_iter=5,
                                 sim_max_iter=5, progress=False)
    again = tf.alpha_uncertainty(model, u, y).to_dict()
    reported = history.alpha_uncertainty
    assert reported.keys() == again.keys()
    assert reported["se"] == pytest.approx(again["se"], rel=1e-9)
    assert reported["ci95"] == pytest.approx(again["ci95"], rel=1e-9)
    assert 0 < reported["se"] < 0.05 and reported["reason"] is None
    _, fixed = tf.identify(u, y, na=2, nb=2, nk=1, rules=1, input_features="none",
                           output_products=False, input_products=False, learn_alpha=False,
                           max_iter=2, sim_max_iter=2, progress=False)
    assert fixed.alpha_uncertainty["se"] is None
    assert "learn_alpha=False" in fixed.alpha_uncertainty["reason"]


def test_more_rows_narrow_it_as_one_over_the_square_root():
    u, y = _data(1200, seed=3)
    model = arx_model(1, A, B, alpha=ALPHA)
    short = tf.alpha_uncertainty(model, torch.from_numpy(u[:300]), torch.from_numpy(y[:300]))
    long = tf.alpha_uncertainty(model, torch.from_numpy(u), torch.from_numpy(y))
    assert short.se / long.se == pytest.approx(2.0, rel=0.25)


def test_recordings_pool_like_a_batch_of_experiments():
    u, y = _data(400, seed=4)
    u_t, y_t = torch.from_numpy(u), torch.from_numpy(y)
    model = arx_model(1, A, B, alpha=ALPHA)
    listed = tf.alpha_uncertainty(model, [(u_t[:200], y_t[:200]), (u_t[200:], y_t[200:])])
    batch = tf.alpha_uncertainty(model, u_t.reshape(2, 200, 1), y_t.reshape(2, 200, 1))
    assert listed.se == pytest.approx(batch.se, rel=1e-9)
    assert listed.n_rows == batch.n_rows == 2 * (200 - model.max_lag)
    uneven = tf.alpha_uncertainty(model, [(u_t[:150], y_t[:150]), (u_t[150:], y_t[150:])])
    assert uneven.n_rows == 400 - 2 * model.max_lag
    assert uneven.se == pytest.approx(batch.se, rel=0.1)


def test_long_recordings_sample_windows_and_agree_with_the_whole_run(monkeypatch):
    u, y = _data(1500, seed=5)
    model = arx_model(1, A, B, alpha=ALPHA)
    whole = tf.alpha_uncertainty(model, torch.from_numpy(u), torch.from_numpy(y))
    monkeypatch.setattr(simulation, "AUTO_MIN_ROWS", 500)
    monkeypatch.setattr(simulation, "AUTO_WIDTH", 100)
    monkeypatch.setattr(simulation, "AUTO_MAX_WINDOWS", 8)  # 800 of the 1498 rows
    windows = tf.alpha_uncertainty(model, torch.from_numpy(u), torch.from_numpy(y))
    assert windows.n_rows == whole.n_rows
    assert windows.se == pytest.approx(whole.se, rel=0.15)
    assert windows.se != whole.se  # the windows ran, not the whole run


def test_what_the_data_cannot_give_is_said():
    u, y = _data(200)
    u_t, y_t = torch.from_numpy(u), torch.from_numpy(y)
    model = arx_model(1, A, B, alpha=ALPHA)
    fixed = tf.alpha_uncertainty(model, u_t, y_t, learn_alpha=False)
    assert fixed.se is None and "learn_alpha=False" in fixed.reason
    unstable = arx_model(1, [-1.8], B, alpha=0.1)  # y(k) = 1.8 Δy(k-1) + …: grows
    unstable.fit_standardization(u_t[None], y_t[None, :, None])  # the output range: its bound
    diverged = tf.alpha_uncertainty(unstable, u_t, y_t)
    assert diverged.se is None and "diverges" in diverged.reason and diverged.rms is None
    still = tf.alpha_uncertainty(arx_model(1, [], B, alpha=ALPHA), 0.0 * u_t, y_t)
    assert still.se is None and "does not move" in still.reason
    pinned = arx_model(1, A, B, alpha=ALPHA)
    with torch.no_grad():
        pinned.gl.raw_alpha.fill_(800.0)  # the sigmoid saturated: α on its upper bound
    bound = tf.alpha_uncertainty(pinned, u_t, y_t)
    assert bound.se is None and "bound" in bound.reason
    few = tf.alpha_uncertainty(model, u_t[:5], y_t[:5])  # 3 rows for 4 parameters
    assert few.se is None and "not determined" in few.reason and few.n_parameters == 3
    assert bound.to_dict()["ci95"] is None


def test_bad_input_gets_one_clear_error():
    u, y = _data(100)
    u_t, y_t = torch.from_numpy(u), torch.from_numpy(y)
    with pytest.raises(NotFittedError):
        tf.alpha_uncertainty(FractionalTSModel(1, 1, 2, 1), u_t, y_t)
    model = arx_model(1, A, B, alpha=ALPHA)
    with pytest.raises(ValueError, match="input channel"):
        tf.alpha_uncertainty(model, torch.cat([u_t, u_t], dim=1), y_t)
    with pytest.raises(ValueError, match="max_lag"):
        tf.alpha_uncertainty(model, u_t[:2], y_t[:2])
    with pytest.raises(TypeError, match="needs y"):
        tf.alpha_uncertainty(model, u_t)
    with pytest.raises(ValueError, match=r"finite|NaN"):
        tf.alpha_uncertainty(model, u_t, torch.full_like(y_t, math.nan))
