"""Tests of torchfuzzy.model.FractionalTSModel: prediction, rules, persistence, the simulate door
(the free run itself: test_simulate.py)."""

from __future__ import annotations

import copy
import errno
import io
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchfuzzy.model import FractionalTSModel, NotFittedError
from torchfuzzy.regressors import fractional_regressor

from .arx import F64, arx_model, signals


# -- shapes ------------------------------------------------------------------------------------
@settings(max_examples=12, deadline=None)
@given(batch=st.integers(1, 3), time=st.integers(8, 30), n_inputs=st.integers(1, 3),
       na=st.integers(0, 3), nb=st.integers(1, 3), nk=st.integers(0, 2), n_rules=st.integers(1, 4))
def test_shapes(batch, time, n_inputs, na, nb, nk, n_rules) -> None:
    model = FractionalTSModel(n_inputs, na, nb, nk, alpha=0.7)
    g = torch.Generator().manual_seed(time)
    model.set_rules(torch.randn(n_rules, model.n_antecedents, generator=g, dtype=F64), 1.5)
    with torch.no_grad():
        model.consequent.theta.normal_(0.0, 0.1)
    u, y = signals(batch, time, n_inputs)
    model.fit_standardization(u, y)
    out = model(u, y)
    assert out.shape == (batch, time - model.max_lag, 1)
    k0 = model.max_lag
    sim = model.simulate(u[:, k0:], y[:, :k0], u[:, :k0])
    assert sim.shape == (batch, time - k0, 1)
    assert model.simulate(u).shape == (batch, time, 1)
    assert bool(torch.isfinite(sim).all())


def test_one_dimensional_inputs_are_promoted() -> None:
    model = arx_model(2, [0.2], [[0.5, 0.1]])
    u, y = torch.randn(20, dtype=F64), torch.randn(20, dtype=F64)
    assert model(u, y).shape == (1, 20 - model.max_lag, 1)
    assert model.simulate(u).shape == (1, 20, 1)


# -- one rule is a fractional ARX --------------------------------------------------------------
def test_one_rule_is_a_fractional_arx() -> None:
    a, b = [0.3, -0.1, 0.05], [[0.4, 0.2, -0.1]]
    model = arx_model(1, a, b)
    u, y = signals(2, 40, 1, seed=1)
    phi, _ = fractional_regressor(u, y, 0.6, 3, 3, 1)
    theta = torch.tensor([-0.3, 0.1, -0.05, 0.4, 0.2, -0.1], dtype=F64)
    torch.testing.assert_close(model(u, y), phi @ theta[:, None], rtol=1e-12, atol=1e-12)


def test_fit_consequents_one_rule_matches_numpy_lstsq() -> None:
    model = FractionalTSModel(1, 2, 2, alpha=0.6)
    model.set_rules(torch.zeros(1, 4, dtype=F64))
    u, y = signals(1, 80, 1, seed=2)
    model.fit_standardization(u, y).fit_consequents(u, y, ridge=0.0)
    phi, target = fractional_regressor(u, y, 0.6, 2, 2, 1)
    ref = np.linalg.lstsq(phi[0].numpy(), target[0, :, 0].numpy(), rcond=None)[0]
    np.testing.assert_allclose(model.consequent.theta.detach()[0].numpy(), ref, rtol=1e-9)


def test_alpha_one_gives_first_differences() -> None:
    model = FractionalTSModel(1, 2, 2, alpha=1.0)
    u, y = signals(1, 15, 1, seed=3)
    phi, target = model.regressors(u, y)
    yd = y[0, :, 0]
    ud = u[0, :, 0]
    dy = torch.cat([yd[:1], yd[1:] - yd[:-1]])
    du = torch.cat([ud[:1], ud[1:] - ud[:-1]])
    k = torch.arange(2, 15)
    expected = torch.stack([dy[k - 1], dy[k - 2], du[k - 1], du[k - 2]], -1)
    torch.testing.assert_close(phi[0], expected, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(target[0, :, 0], yd[2:])


def test_fit_standardization_sets_buffers() -> None:
    model = FractionalTSModel(1, 2, 1, antecedent=[0, 2])
    u, y = signals(2, 50, 1, seed=4)
    model.fit_standardization(u, y)
    phi, _ = model.regressors(u, y)
    z = phi[..., [0, 2]].reshape(-1, 2)
    torch.testing.assert_close(model.z_mean, z.mean(0))
    torch.testing.assert_close(model.z_std, z.std(0, correction=0))
    torch.testing.assert_close(model.y_range, torch.stack([y.min(), y.max()]))
    zs = model.antecedent_samples(u, y).reshape(-1, 2)
    torch.testing.assert_close(zs.mean(0), torch.zeros(2, dtype=F64), atol=1e-12, rtol=0)


# -- the rule base -------------------------------------------------------------------------------
def test_rules_follow_the_paper_sign_convention_and_tables() -> None:
    a, b = [0.3, -0.1], [[0.4, 0.2, 0.05]]
    model = arx_model(2, a, b, bias=True)
    with torch.no_grad():
        model.consequent.theta[1, -1] = 0.25
    rb = model.rules()
    torch.testing.assert_close(rb.a, torch.tensor([a, a], dtype=F64))
    torch.testing.assert_close(rb.b, torch.tensor([b[0], b[0]], dtype=F64))
    torch.testing.assert_close(rb.bias, torch.tensor([0.0, 0.25], dtype=F64))
    assert rb.alpha == pytest.approx(0.6)
    md = rb.to_markdown()
    assert "| Rule | a_l1 | a_l2 | b_l1 | b_l2 | b_l3 | c_l |" in md
    assert "| R1 | 0.30000 | -0.10000 | 0.40000 |" in md and "| R2 |" in md
    lines = rb.to_csv().strip().splitlines()
    assert lines[0] == "rule,a_l1,a_l2,b_l1,b_l2,b_l3,c_l"
    values = [float(v) for v in lines[2].split(",")[1:]]
    assert values == [0.3, -0.1, 0.4, 0.2, 0.05, 0.25]


def test_miso_rule_column_names() -> None:
    model = arx_model(1, [0.1], [[0.2], [0.3, 0.4]], n_inputs=2)
    assert model.rules().b_names == ("b1_l1", "b2_l1", "b2_l2")


# -- persistence, dtype, device --------------------------------------------------------------------
def _fitted_model() -> tuple[FractionalTSModel, torch.Tensor, torch.Tensor]:
    model = FractionalTSModel(1, 3, 2, alpha=0.65, per_dimension_width=True)
    g = torch.Generator().manual_seed(14)
    model.set_rules(torch.randn(4, 5, generator=g, dtype=F64),
                    torch.rand(4, 5, generator=g, dtype=F64) + 0.5)
    u, y = signals(2, 60, 1, seed=15)
    model.fit_standardization(u, y).fit_consequents(u, y)
    return model, u, y


def test_save_load_round_trip_is_bit_identical(tmp_path) -> None:
    model, u, y = _fitted_model()
    path = tmp_path / "model.pt"
    model.save(path)
    loaded = FractionalTSModel.load(path)
    assert loaded.settings() == model.settings()
    assert torch.equal(loaded(u, y), model(u, y))
    sim = model.simulate(u[:, 5:], y[:, :5], u[:, :5])
    assert torch.equal(loaded.simulate(u[:, 5:], y[:, :5], u[:, :5]), sim)
    for name, buf in model.named_buffers():
        assert torch.equal(dict(loaded.named_buffers())[name], buf)
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    assert torch.equal(FractionalTSModel.load(buffer, map_location="cpu")(u, y), model(u, y))


def test_load_rejects_other_files(tmp_path) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("not a checkpoint\n")
    with pytest.raises(ValueError, match="not a FractionalTSModel checkpoint"):
        FractionalTSModel.load(text)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    with pytest.raises(ValueError, match="format tag"):
        FractionalTSModel.load(other)
    model, _, _ = _fitted_model()
    old = tmp_path / "old.pt"
    model.save(old)
    obj = torch.load(old, weights_only=True)
    obj["version"] = 999
    torch.save(obj, old)
    with pytest.raises(ValueError, match="version 999"):
        FractionalTSModel.load(old)


def test_save_to_a_path_is_atomic(tmp_path, monkeypatch) -> None:
    model, _, _ = _fitted_model()
    path = tmp_path / "model.pt"
    model.save(path)
    before = path.read_bytes()

    def full_disk(obj, f, *args, **kwargs):
        Path(f).write_bytes(b"half a file")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", full_disk)
    with pytest.raises(OSError, match="No space left"):
        FractionalTSModel(1, 2, 2, n_rules=1).save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["model.pt"]  # no temporary left behind


def test_dtype_and_device_are_those_of_parameters_and_buffers(device: torch.device) -> None:
    model = FractionalTSModel(1, 2, 2).to(device)
    assert (model.dtype, model.device.type) == (torch.float64, device.type)
    model = model.to(torch.float32)
    model.set_rules(torch.zeros(3, 4))  # rules built later follow the model
    assert model.dtype == torch.float32
    for t in [*model.parameters(), *model.buffers()]:
        assert (t.dtype, t.device) == (model.dtype, model.device)


def test_to_float32_moves_parameters_and_buffers() -> None:
    model, u, y = _fitted_model()
    ref_pred, ref_sim = model(u, y), model.simulate(u)
    model32 = model.to(torch.float32)
    for t in [*model32.parameters(), *model32.buffers()]:
        assert t.dtype == torch.float32
    pred = model32(u.float(), y.float())
    sim = model32.simulate(u.float())
    assert pred.dtype == sim.dtype == torch.float32
    torch.testing.assert_close(pred.double(), ref_pred, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(sim.double(), ref_sim, rtol=1e-3, atol=1e-3)


def test_mixed_dtypes_follow_the_input() -> None:
    model, u, y = _fitted_model()
    model32 = copy.deepcopy(model).to(torch.float32)
    upcast = copy.deepcopy(model32).to(torch.float64)  # the same float32-rounded parameters
    pred, sim = model32(u, y), model32.simulate(u)
    assert pred.dtype == sim.dtype == torch.float64
    torch.testing.assert_close(pred, upcast(u, y), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(sim, upcast.simulate(u), rtol=1e-5, atol=1e-5)
    assert model(u.float(), y.float()).dtype == model.simulate(u.float()).dtype == torch.float32


def test_column_names_survive_save_and_load(tmp_path) -> None:
    model, u, y = _fitted_model()
    model.save(tmp_path / "old.pt")
    assert FractionalTSModel.load(tmp_path / "old.pt").signals is None
    model.signals = {"inputs": ["voltage"], "output": "speed", "time": "t", "sampling_time": 0.01}
    model.save(tmp_path / "named.pt")
    loaded = FractionalTSModel.load(tmp_path / "named.pt")
    assert loaded.signals == model.signals
    assert torch.equal(loaded(u, y), model(u, y))


# -- errors ----------------------------------------------------------------------------------------
def test_bad_inputs_are_reported() -> None:
    model, u, y = _fitted_model()
    with pytest.raises(ValueError, match="same batch size and length"):
        model(u, y[:, :-1])
    with pytest.raises(ValueError, match="same batch size and length"):
        model(u, y[:1])
    with pytest.raises(ValueError, match="1 input channel"):
        model(torch.cat([u, u], -1), y)
    with pytest.raises(ValueError, match="at least 4 are needed"):
        model(u[:, :3], y[:, :3])
    bad = y.clone()
    bad[1, 7, 0] = float("nan")
    with pytest.raises(ValueError, match=r"y contains 1 non-finite .* index \(1, 7, 0\)"):
        model(u, bad)
    with pytest.raises(TypeError, match="floating"):
        model(u.long(), y)
    with pytest.raises(ValueError, match="at least 3 are needed"):
        model.simulate(u, y[:, :2], u[:, :2])
    with pytest.raises(ValueError, match="give both y_init and u_init"):
        model.simulate(u, y_init=y[:, :5])
    with pytest.raises(ValueError, match="batch size 1 but u has 2"):
        model.simulate(u, y[:1, :5], u[:1, :5])
    with pytest.raises(ValueError, match="non-finite"):
        model.simulate(bad)
    with pytest.raises(ValueError, match="centers must have shape"):
        model.set_rules(torch.zeros(3, 2, dtype=F64))
    with pytest.raises(ValueError, match="widths must be"):
        FractionalTSModel(1, 3, 2).set_rules(torch.zeros(3, 5, dtype=F64), torch.ones(4))
    with pytest.raises(ValueError, match="antecedent"):
        FractionalTSModel(1, 2, 2, antecedent=[0, 9])


def test_use_before_rules_is_reported() -> None:
    model = FractionalTSModel(1, 2, 2)
    u, y = signals(1, 20, 1)
    for call in (lambda: model(u, y), lambda: model.simulate(u), model.rules):
        with pytest.raises(NotFittedError, match="set_rules"):
            call()
    assert issubclass(NotFittedError, ValueError)
