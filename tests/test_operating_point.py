"""The operating point: a model that works around (u0, y0) answers in the user's units through
every door (forward, simulate, export, save/load, the rule table), and identify finds it."""

from __future__ import annotations

import copy

import pytest
import torch

from torchfuzzy import FractionalTSModel, identify
from torchfuzzy.export import FreeRunSimulator, OneStepPredictor

F64 = torch.float64


def _model() -> FractionalTSModel:
    g = torch.Generator().manual_seed(0)
    m = FractionalTSModel(2, na=2, nb=(2, 1), nk=1, alpha=0.6).double()
    u = torch.randn(1, 80, 2, generator=g, dtype=F64)
    y = torch.randn(1, 80, 1, generator=g, dtype=F64) * 0.1
    m.fit_standardization(u, y)
    m.set_rules(torch.randn(3, m.n_antecedents, generator=g, dtype=F64),
                torch.full((3,), 1.5, dtype=F64))
    m.fit_consequents(u, y)
    return m


def test_every_door_works_in_the_users_units():
    """With (u0, y0) set, the model on (u0 + u, y0 + y) equals the plain model on (u, y),
    plus y0: forward, simulate from a warm-up and from rest, and both export modules."""
    plain = _model()
    shifted = copy.deepcopy(plain).set_operating_point(torch.tensor([5.0, -2.0]), 40.0)
    g = torch.Generator().manual_seed(1)
    u = torch.randn(2, 60, 2, generator=g, dtype=F64)
    y = torch.randn(2, 60, 1, generator=g, dtype=F64) * 0.1
    u0 = torch.tensor([5.0, -2.0], dtype=F64)
    with torch.no_grad():
        torch.testing.assert_close(shifted(u + u0, y + 40.0), plain(u, y) + 40.0)
        sim_plain = plain.simulate(u[:, 30:], y[:, :30], u[:, :30])
        torch.testing.assert_close(
            shifted.simulate(u[:, 30:] + u0, y[:, :30] + 40.0, u[:, :30] + u0), sim_plain + 40.0
        )
        torch.testing.assert_close(shifted.simulate(u + u0), plain.simulate(u) + 40.0)
        torch.testing.assert_close(OneStepPredictor(shifted)(u + u0, y + 40.0),
                                   plain(u, y) + 40.0)
        torch.testing.assert_close(
            FreeRunSimulator(shifted)(u[:, 30:] + u0, y[:, :30] + 40.0, u[:, :30] + u0),
            sim_plain + 40.0,
        )


def test_evaluation_code_outside_the_model_works_in_the_users_units():
    """The CLI's metrics (experiment.evaluate), the α profile and the estimator's score hand the
    user's data to forward/simulate, which take off the operating point themselves: it must not
    be taken off twice. (Around 40 °C, the CLI once reported a one-step fit of -4e10 %.)"""
    from torchfuzzy.experiment import evaluate
    from torchfuzzy.identification import alpha_profile
    from torchfuzzy.identification.estimator import FractionalTSRegressor

    plain = _model()
    u0 = torch.tensor([5.0, -2.0], dtype=F64)
    shifted = copy.deepcopy(plain).set_operating_point(u0, 40.0)
    g = torch.Generator().manual_seed(2)
    u = torch.randn(1, 80, 2, generator=g, dtype=F64)
    y = torch.randn(1, 80, 1, generator=g, dtype=F64) * 0.1
    got, _ = evaluate(shifted, u + u0, y + 40.0, 50)
    want, _ = evaluate(plain, u, y, 50)
    for part in ("train", "test"):
        for mode in ("prediction", "simulation"):
            assert got[part][mode]["fit"] == pytest.approx(want[part][mode]["fit"], rel=1e-9)
    got = alpha_profile(shifted, u + u0, y + 40.0, [0.3, 0.7])
    want = alpha_profile(plain, u, y, [0.3, 0.7])
    for a, b in zip(got, want):
        assert a["holdout"] == pytest.approx(b["holdout"], rel=1e-9)
        assert a["free_run"] == pytest.approx(b["free_run"], rel=1e-9)
    est = FractionalTSRegressor()
    est.model_ = shifted
    plain_est = FractionalTSRegressor()
    plain_est.model_ = plain
    assert est.score(u + u0, y + 40.0) == pytest.approx(plain_est.score(u, y), rel=1e-9)
    assert est.score(u + u0, y + 40.0, mode="prediction") == pytest.approx(
        plain_est.score(u, y, mode="prediction"), rel=1e-9
    )


def test_the_operating_point_is_saved_and_shown(tmp_path):
    m = _model().set_operating_point([5.0, -2.0], 40.0)
    m.save(tmp_path / "m.pt")
    back = FractionalTSModel.load(tmp_path / "m.pt")
    assert back.operating_point[0].tolist() == [5.0, -2.0]
    assert back.operating_point[1].tolist() == [40.0]
    rules = back.rules()
    assert rules.u0 == (5.0, -2.0) and rules.y0 == 40.0
    assert "Operating point: u0 = (5, -2), y0 = 40" in rules.to_markdown()
    assert "Operating point" not in _model().rules().to_markdown()


def test_bad_operating_points_are_refused():
    m = _model()
    with pytest.raises(ValueError, match="2 finite input level"):
        m.set_operating_point([1.0, float("nan")], 0.0)
    with pytest.raises(ValueError, match="one finite output level"):
        m.set_operating_point([1.0, 2.0], [1.0, 2.0])


def _heater(n: int = 600, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """A first-order heater around 5 V / 40 °C: steps of the voltage, lagged temperature."""
    g = torch.Generator().manual_seed(seed)
    levels = 5.0 + torch.randn(n // 30, generator=g, dtype=F64)
    u = levels.repeat_interleave(30)
    y = torch.empty(n, dtype=F64)
    y[0] = 40.0
    for k in range(1, n):
        y[k] = 0.9 * y[k - 1] + 0.1 * (40.0 + 3.0 * (u[k - 1] - 5.0))
    return u, y + 0.02 * torch.randn(n, generator=g, dtype=F64)


def test_identify_fits_a_recording_at_an_operating_point():
    """The default fit of a heater at 5 V / 40 °C follows it in free run on new data."""
    u, y = _heater()
    model, history = identify(u[:400], y[:400], max_order=3, max_delay=1, progress=False)
    assert history.structure["offset"] in ("mean", "none")
    with torch.no_grad():
        y_sim = model.simulate(u[400:], y_init=y[:400], u_init=u[:400])[0, :, 0]
    fit = 100 * (1 - (y[400:] - y_sim).norm() / (y[400:] - y[400:].mean()).norm())
    assert fit > 90, fit


def test_a_given_operating_point_is_used():
    u, y = _heater()
    model, _ = identify(u[:400], y[:400], na=1, nb=1, nk=1, max_order=2,
                        operating_point=(5.0, 40.0), progress=False)
    assert model.operating_point[0].tolist() == [5.0]
    assert model.operating_point[1].tolist() == [40.0]
    with pytest.raises(ValueError, match="operating_point must be"):
        identify(u[:400], y[:400], operating_point=([1.0, 2.0], 0.0), progress=False)


def _through_the_origin(n: int = 400, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """A plant whose zero is physical: at rest at 0 before the recording (the zero history the
    model assumes), steps of u between 3 and 7 from the first sample on."""
    g = torch.Generator().manual_seed(seed)
    u = (3.0 + 4.0 * torch.rand(n // 40, generator=g, dtype=F64)).repeat_interleave(40)
    y = torch.zeros(n, dtype=F64)
    for k in range(1, n):
        y[k] = 0.9 * y[k - 1] + 0.3 * u[k - 1]
    return u, y + 0.01 * torch.randn(n, generator=g, dtype=F64)


def test_auto_records_what_it_compared():
    """offset="auto" keeps both held-out RMSEs in the structure report (the CLI's note rests on
    them); without a constant term the units' zero wins where it is the plant's rest (with one,
    the model around the means is as good), and a fixed offset compares nothing."""
    u, y = _through_the_origin()
    kw = dict(max_order=2, max_delay=1, rules=1, max_iter=3, sim_max_iter=2, progress=False)
    _, history = identify(u, y, offset="auto", bias=False, **kw)
    compared = history.structure["offset_rmse"]
    assert set(compared) == {"mean", "none"}
    assert history.structure["offset"] == "none"
    assert compared["none"] < compared["mean"]
    _, history = identify(u, y, offset="mean", bias=False, **kw)
    assert history.structure["offset"] == "mean" and "offset_rmse" not in history.structure


@pytest.mark.parametrize("zero_rmse, kept", [(0.99, "mean"), (0.97, "none")])
def test_auto_keeps_the_units_zero_only_by_a_margin(monkeypatch, zero_rmse, kept):
    """A near-tie goes to the training means, whose model is the same in any units; the units'
    zero has to lower the held-out RMSE by OFFSET_MARGIN (2 %)."""
    from torchfuzzy import Settings
    from torchfuzzy.identification import pipeline
    from torchfuzzy.identification.structure import Structure

    assert pipeline.OFFSET_MARGIN == 0.02

    def search(s, u, y, t0, lengths, basis, tick=None, **kw):
        centred = abs(float(y.mean())) < 1.0  # around the means, not around the units' zero
        return Structure(1, (1,), (1,), 0.5, {"best": {"rmse": 1.0 if centred else zero_rmse}})

    monkeypatch.setattr(pipeline, "_search", search)
    u, y = _heater()
    _, y0, structure, _, _ = pipeline._structure_and_offset(
        Settings(offset="auto", bias=False), u[None, :, None], y[None, :, None], None, None, None
    )
    assert structure.report["offset"] == kept
    assert structure.report["offset_rmse"] == {"mean": 1.0, "none": zero_rmse}
    assert (float(y0[0]) != 0.0) == (kept == "mean")


def _options(monkeypatch, results):
    """_structure_and_offset with a stub search: ``results[bias]`` is the (tail RMSE, the
    earlier-tail report) of the option without/with the constant term."""
    from torchfuzzy import Settings
    from torchfuzzy.identification import pipeline
    from torchfuzzy.identification.structure import Structure

    def search(s, u, y, t0, lengths, basis, tick=None, **kw):
        rmse, earlier = results[s.bias]
        report = {"best": {"rmse": rmse}, "earlier": earlier}
        return Structure(1, (1,), (1,), 0.5, report, bias=s.bias)

    monkeypatch.setattr(pipeline, "_search", search)
    u, y = _heater()
    return pipeline._structure_and_offset(
        Settings(), u[None, :, None], y[None, :, None], None, None, None
    )[2]


def _ran(rmse):
    return {"rmse": rmse, "diverged": False}


DIVERGED = {"rmse": None, "diverged": True}


@pytest.mark.parametrize(
    ("with_bias", "kept"),
    [
        ((0.99, None), False),  # a near-tie: the simpler model, without the constant
        ((0.97, None), True),  # 3 % better on the held-out tail: kept
        ((0.97, _ran(5.0)), True),  # its winner also runs one tail earlier
        ((0.5, DIVERGED), False),  # every candidate of its search diverges one tail earlier
    ],
)
def test_the_constant_term_is_kept_only_where_it_holds(monkeypatch, with_bias, kept):
    """Issue 16: bias="auto" (the default) searches without and with a constant term around the
    training means. The constant is kept only if it lowers the held-out RMSE by OFFSET_MARGIN;
    an option whose every candidate diverges one tail earlier loses."""
    earlier = None if with_bias[1] is None else _ran(1.0)
    structure = _options(monkeypatch, {False: (1.0, earlier), True: with_bias})
    assert structure.bias is kept and structure.report["bias"] is kept
    options = structure.report["options"]
    assert [o["bias"] for o in options] == [False, True]
    assert [o["rmse"] for o in options] == [1.0, with_bias[0]]


def test_where_every_option_diverges_one_tail_earlier_the_first_is_kept(monkeypatch):
    """Nothing holds one tail earlier: no option has shown it beats the simplest one."""
    structure = _options(monkeypatch, {False: (1.0, DIVERGED), True: (0.5, DIVERGED)})
    assert structure.bias is False


def _settling(n: int = 400, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """A slow plant recorded from far below its equilibrium (a heater switched on at the first
    sample): the training means are not an equilibrium, so the model around them needs a
    constant term, as the DaISy heating system does."""
    g = torch.Generator().manual_seed(seed)
    u = (5.0 + torch.rand(n // 25, generator=g, dtype=F64)).repeat_interleave(25)
    y = torch.zeros(n, dtype=F64)
    y[0] = 20.0
    for k in range(1, n):
        y[k] = 0.97 * y[k - 1] + 0.2 * u[k - 1] + 0.6  # equilibrium 20 + 6.7 u
    return u, y + 0.01 * torch.randn(n, generator=g, dtype=F64)


def test_identify_finds_the_constant_term_a_settling_recording_needs():
    """Around the training means of a recording that settles from far off its equilibrium, the
    model without a constant is biased; the default search keeps the constant and the free
    run follows new data."""
    from torchfuzzy import fit_percent

    u, y = _settling(600)
    kw = dict(max_order=2, max_delay=1, rules=1, max_iter=3, sim_max_iter=2, progress=False)
    model, history = identify(u[:400], y[:400], **kw)
    assert model.bias and history.structure["bias"] is True
    options = {o["bias"]: o["rmse"] for o in history.structure["options"]}
    assert options[True] < 0.5 * options[False]
    with torch.no_grad():
        y_sim = model.simulate(u[400:], y_init=y[:400], u_init=u[:400])[0, :, 0]
    assert float(fit_percent(y[400:], y_sim)) > 95
    model, history = identify(u[:400], y[:400], bias=False, **kw)
    assert not model.bias and "options" not in history.structure
