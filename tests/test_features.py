"""Input features before Δ^α (issue 11): analytic values of each basis, gradients, bad input,
persistence, and the identification recovering α of a fractional Hammerstein system that the
features make exact."""

from __future__ import annotations

import pytest
import torch

import torchfuzzy
from torchfuzzy import FractionalTSModel, identify
from torchfuzzy.datasets import fractional_hammerstein
from torchfuzzy.features import BASES, InputFeatures
from torchfuzzy.identification.settings import INPUT_FEATURES, Settings

F64 = torch.float64


def test_settings_name_every_basis():
    assert INPUT_FEATURES == ("none", *BASES, "auto")


def test_poly_features_are_scaled_powers():
    """r = max |u| = 3: u, u²/3, u³/9 — each feature keeps u's units and size."""
    u = torch.tensor([1.0, 2.0, -3.0], dtype=F64)[None, :, None]
    f = InputFeatures(1, "poly", degree=3).fit(u)
    expected = torch.stack([u[0, :, 0], u[0, :, 0] ** 2 / 3, u[0, :, 0] ** 3 / 9], -1)
    torch.testing.assert_close(f(u)[0], expected, rtol=0, atol=1e-15)
    assert f.names(["u"]) == ["u", "u^2", "u^3"]


def test_partition_features_split_the_input_and_peak_at_their_centres():
    """Σ_i u·μ_i(u) = u (the memberships are normalised); at the lowest training level the
    first set dominates, at the highest the last."""
    g = torch.Generator().manual_seed(0)
    u = (torch.rand(1, 200, 2, generator=g, dtype=F64) - 0.3) * torch.tensor([1.0, 10.0])
    f = InputFeatures(2, "partition", sets=4).fit(u)
    out = f(u)
    assert out.shape == (1, 200, 8)
    torch.testing.assert_close(out.reshape(1, 200, 2, 4).sum(-1), u, rtol=0, atol=1e-14)
    mu = f._memberships(torch.stack([f.low, f.high])[None].to(F64))[0]  # (2 levels, 2, 4)
    assert bool((mu[0].argmax(-1) == 0).all()) and bool((mu[1].argmax(-1) == 3).all())
    assert f.names(["u1", "u2"])[:2] == ["u1·μ1", "u1·μ2"]


def test_the_partition_is_held_at_its_edge_and_the_polynomial_extrapolates_as_itself():
    """Beyond the range it was fitted on, each partition feature keeps its value at the nearest
    edge (its sets say nothing past the outer ones); the polynomial, a global form, stays
    u, u²/r, u³/r² everywhere."""
    g = torch.Generator().manual_seed(2)
    u = torch.rand(1, 200, 2, generator=g, dtype=F64) * torch.tensor([3.0, 0.5], dtype=F64) - 1.0
    part = InputFeatures(2, "partition", sets=3).fit(u)
    low, high = part.low.to(F64), part.high.to(F64)
    outside = torch.stack([low - 2.0, high + 3.0, low - 1e-3, high + 50.0])[None]  # (1, 4, 2)
    edges = torch.stack([low, high, low, high])[None]
    torch.testing.assert_close(part(outside), part(edges), rtol=0, atol=0)
    inside = low + (high - low) * torch.rand(1, 50, 2, generator=g, dtype=F64)
    unclipped = (inside[..., None] * part._memberships(inside)).reshape(1, 50, 6)
    torch.testing.assert_close(part(inside), unclipped, rtol=0, atol=0)
    poly = InputFeatures(2, "poly", degree=3).fit(u)
    r = torch.maximum(low.abs(), high.abs())
    for x in (inside, outside):
        expected = torch.stack([x, x**2 / r, x**3 / r**2], dim=-1).reshape(1, x.shape[1], 6)
        torch.testing.assert_close(poly(x), expected, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("basis", BASES)
def test_gradcheck_wrt_the_input(basis):
    g = torch.Generator().manual_seed(1)
    u = torch.randn(1, 30, 2, generator=g, dtype=F64)
    f = InputFeatures(2, basis, degree=3, sets=2).fit(u)
    assert torch.autograd.gradcheck(f, (u.clone().requires_grad_(True),))


@pytest.mark.parametrize(
    ("kwargs", "data", "error", "match"),
    [
        ({"basis": "spline"}, None, ValueError, r"unknown basis 'spline'.*'poly', 'partition'"),
        ({"degree": 0}, None, ValueError, r"degree must be an int >= 1"),
        ({"degree": 2.0}, None, TypeError, r"degree must be an int"),
        ({"basis": "partition", "sets": 1}, None, ValueError, r"sets must be an int >= 2"),
        ({}, "constant", ValueError, r"input 2 is constant on the training data"),
        ({"basis": "partition", "sets": 8}, "short", ValueError,
         r"feature_sets=8 is finer than the data allow"),
    ],
)
def test_bad_input_is_refused_with_what_to_do(kwargs, data, error, match):
    def make():
        f = InputFeatures(2, **kwargs)
        if data == "constant":
            u = torch.stack([torch.linspace(-1, 1, 50), torch.full((50,), 3.0)], -1)
            f.fit(u[None].to(F64))
        elif data == "short":
            f.fit(torch.linspace(-1, 1, 40, dtype=F64)[None, :, None].expand(1, 40, 2))

    with pytest.raises(error, match=match):
        make()


def test_identify_refuses_bad_feature_settings_by_name():
    u, y, _ = fractional_hammerstein(200, alpha=0.5, nonlinearity="quadratic", seed=1)
    with pytest.raises(ValueError, match=r"unknown input_features 'cubic'.*'auto'"):
        identify(u, y, input_features="cubic")
    with pytest.raises(ValueError, match=r"feature_degree must be an int >= 1"):
        Settings(feature_degree=0)
    with pytest.raises(ValueError, match=r"finer than the data allow"):
        identify(u, y, input_features="partition", feature_sets=40, na=2, nb=2, nk=1,
                 alpha0=0.5, progress=False)


def _fitted_feature_model() -> tuple[FractionalTSModel, torch.Tensor, torch.Tensor]:
    u, y, _ = fractional_hammerstein(300, alpha=0.5, nonlinearity="quadratic", seed=2)
    u, y = u[None, :, None], y[None, :, None]
    model = FractionalTSModel(1, 2, 2, 1, alpha=0.5, input_features="poly", feature_degree=2)
    model.fit_standardization(u, y)
    model.set_rules(torch.tensor([[0.0] * 6, [0.5] * 6], dtype=F64), widths=2.0)
    model.fit_consequents(u, y)
    return model, u, y


def test_a_feature_model_saves_loads_and_names_its_columns(tmp_path):
    model, u, y = _fitted_feature_model()
    path = tmp_path / "m.pt"
    model.save(path)
    loaded = FractionalTSModel.load(path)
    assert loaded.features is not None and loaded.features.degree == 2
    assert torch.equal(loaded(u, y), model(u, y))
    assert torch.equal(loaded.simulate(u[:, 10:], y[:, :10], u[:, :10]),
                       model.simulate(u[:, 10:], y[:, :10], u[:, :10]))
    assert model.regressor_names == ["Δy(k-1)", "Δy(k-2)", "Δu(k-1)", "Δu(k-2)",
                                     "Δu^2(k-1)", "Δu^2(k-2)"]
    assert model.rules().b_names == ("b[u]_l1", "b[u]_l2", "b[u^2]_l1", "b[u^2]_l2")


def test_alpha_of_an_exact_fractional_hammerstein_is_recovered():
    """v = u + u²/2 is in the span of the degree-2 features, so the one-rule model contains the
    noise-free system: the fit finds α to 1e-3 and the free run is exact."""
    u, y, _ = fractional_hammerstein(600, alpha=0.45, nonlinearity="quadratic", noise=0.0,
                                     seed=3)
    model, history = identify(u[:400], y[:400], input_features="poly", feature_degree=2,
                              rules=1, offset="none", max_order=3, max_delay=1,
                              progress=False)
    assert model.features is not None and history.structure["input_features"] == "poly"
    assert float(model.alpha.detach()) == pytest.approx(0.45, abs=1e-3)
    with torch.no_grad():
        y_sim = model.simulate(u[400:, None], y_init=y[:400, None], u_init=u[:400, None])
    assert float(torchfuzzy.fit_percent(y[400:], y_sim[0, :, 0])) > 99.0


def test_the_default_keeps_input_features_where_they_help_and_refuses_them_where_not():
    """input_features="auto" is the default: a basis on a Hammerstein system, none (the paper's
    φ) on a linear fractional ARX."""
    assert Settings().input_features == "auto"
    u, y, _ = fractional_hammerstein(600, alpha=0.45, nonlinearity="quadratic", noise=0.01,
                                     seed=4)
    model, history = identify(u[:400], y[:400], rules=1, max_order=3, max_delay=1,
                              progress=False)
    assert history.structure["input_features"] in BASES and model.features is not None
    compared = {b["features"]: b for b in history.structure["bases"]}
    assert list(compared) == ["none", *BASES] and all(b["rmse"] for b in compared.values())
    u, y, _ = fractional_hammerstein(600, alpha=0.45, nonlinearity="identity", noise=0.01,
                                     seed=4)
    model, history = identify(u[:400], y[:400], rules=1, max_order=3, max_delay=1,
                              progress=False)
    assert history.structure["input_features"] == "none" and model.features is None
    # The cubic screens the question (does the gain vary with the level?): where it does not
    # pay, the partition's search is skipped, and the report says why.
    none, poly, partition = history.structure["bases"]
    assert poly["rmse"] > 0.98 * none["rmse"]
    assert partition["rmse"] is None and "gain does not vary" in partition["skipped"]



def test_auto_features_compare_the_bases_on_a_fixed_structure_too():
    """With na, nb, nk and alpha0 given there is no search, but 'auto' still scores each basis
    on the held-out free run of that structure (it silently kept 'none' before)."""
    fixed = {"na": 2, "nb": 2, "nk": 1, "alpha0": 0.45, "rules": 1, "progress": False,
             "input_features": "auto"}
    u, y, _ = fractional_hammerstein(600, alpha=0.45, nonlinearity="quadratic", seed=4)
    model, history = identify(u[:400], y[:400], **fixed)
    assert model.features is not None and history.structure["fixed"]
    u, y, _ = fractional_hammerstein(600, alpha=0.45, nonlinearity="identity", seed=4)
    model, history = identify(u[:400], y[:400], **fixed)
    assert model.features is None and history.structure["input_features"] == "none"


def _saturating_hammerstein() -> tuple[torch.Tensor, ...]:
    return fractional_hammerstein(1000, alpha=0.8, nonlinearity="saturation",
                                  excitation="filtered_noise", noise=0.01, seed=1)


def _test_fit(model: FractionalTSModel, u: torch.Tensor, y: torch.Tensor) -> float:
    with torch.no_grad():
        y_sim = model.simulate(u[500:, None], y_init=y[:500, None], u_init=u[:500, None])
    return float(torchfuzzy.fit_percent(y[500:], y_sim[0, :, 0]))


def test_auto_sets_bend_the_gain_where_a_saturation_has_its_kinks():
    """u clipped to [-0.5, 1] has two kinks inside the input's range: three sets bend the gain
    once, and feature_sets="auto" keeps more where the training tail's free run says so. The
    structure is the true one; only the partition differs."""
    u, y, _ = _saturating_hammerstein()
    true = {"na": 2, "nb": 2, "nk": 1, "rules": 1, "input_features": "partition",
            "progress": False}
    auto, history = identify(u[:500], y[:500], **true)
    three, _ = identify(u[:500], y[:500], feature_sets=3, **true)
    assert auto.features.sets in (5, 7) and history.structure["feature_sets"] == auto.features.sets
    assert three.features.sets == 3
    assert _test_fit(auto, u, y) > _test_fit(three, u, y) + 5.0  # measured 87.7 against 75.3
    assert auto.settings()["feature_sets"] == auto.features.sets  # saved with the model


def test_the_orders_are_searched_again_at_the_partition_kept():
    """Searched with three sets, the saturation Hammerstein's seed 2 makes up for the coarse
    gain curve with na = 10, nb = 1 (α̂ 0.67 against the true 0.8). Once feature_sets="auto"
    keeps a finer partition, the orders are searched again at its set count, and the system's
    own na = nb = 2 lowers the held-out RMSE by more than FEATURE_MARGIN there."""
    u, y, _ = fractional_hammerstein(1000, alpha=0.8, nonlinearity="saturation",
                                     excitation="filtered_noise", noise=0.01, seed=2)
    model, history = identify(u[:500, None], y[:500], input_features="partition", rules=1,
                              progress=False)
    again = history.structure["orders_at_sets"]
    assert again["sets"] == model.features.sets > 3
    assert (again["found"]["na"], again["found"]["nb"]) == (10, [1]) and again["kept"] is True
    assert again["searched"]["rmse"] < 0.98 * again["found"]["rmse"]
    assert (model.na, model.nb, model.nk) == (2, (2,), (1,))
    assert abs(float(model.alpha.detach()) - 0.8) < 0.05
    # orders given: nothing is searched again
    _, fixed = identify(u[:500, None], y[:500], input_features="partition", rules=1, na=10,
                        nb=1, nk=1, progress=False)
    assert "orders_at_sets" not in (fixed.structure or {})


def test_auto_sets_skip_a_count_the_data_cannot_support():
    u, y, _ = _saturating_hammerstein()
    short = {"na": 1, "nb": 1, "nk": 1, "rules": 1, "input_features": "partition",
             "progress": False}
    with pytest.raises(ValueError, match=r"feature_sets=7 is finer than the data allow"):
        identify(u[:60], y[:60], feature_sets=7, **short)
    model, _ = identify(u[:60], y[:60], **short)
    assert model.features.sets in (3, 5)


def test_feature_sets_settings():
    assert Settings().feature_sets == "auto" and Settings(feature_sets=4).feature_sets == 4
    with pytest.raises(ValueError, match=r"feature_sets must be an int >= 2, got 1"):
        Settings(feature_sets=1)
    with pytest.raises(ValueError, match=r"feature_sets must be 'auto' or an integer >= 2"):
        Settings(feature_sets="many")



def _bases_compared(monkeypatch, rmse):
    """``_structure_and_offset`` with a stub search whose held-out RMSE is ``rmse[basis]``, or
    ``rmse[sets]`` for a partition of that many sets: the kept structure and every search run
    as ``(basis, sets)``."""
    from torchfuzzy.identification import pipeline
    from torchfuzzy.identification.structure import Structure

    asked = []

    def search(s, u, y, t0, lengths, basis, tick=None, *, score_fixed=False, sets=None):
        sets = sets or pipeline._sets(s)[0]
        asked.append((basis, sets if basis == "partition" else None))
        score = rmse[sets] if basis == "partition" else rmse[basis]
        return Structure(2, (2,), (1,), 0.5, {"best": {"rmse": score}}, features=basis,
                         feature_sets=sets if basis == "partition" else None)

    monkeypatch.setattr(pipeline, "_search", search)
    u = torch.linspace(-1.0, 1.0, 200, dtype=F64).sin()[None, :, None]
    s = Settings(input_features="auto", offset="mean", bias=False)
    _, _, structure, plain, coarser = pipeline._structure_and_offset(s, u, u.cos(), None, None,
                                                                     None)
    return structure, plain, coarser, asked


@pytest.mark.parametrize(
    ("three_sets", "kept", "finer_searched"),
    [
        (0.99, ("partition", 7), True),  # below the cubic within the margin: it competes at 7
        (1.01, ("poly", None), False),  # above the cubic: the cubic stays, nothing more is run
        (0.97, ("partition", 7), True),  # 3 % below: kept outright, then refined as always
    ],
)
def test_a_partition_tied_with_the_cubic_competes_at_its_best_set_count(
    monkeypatch, three_sets, kept, finer_searched
):
    """A saturation's two kinks need five or seven sets: where three sets already score below
    the cubic but within FEATURE_MARGIN, the partition's finer set counts are searched before
    the tie is decided (the known-truth saturating Hammerstein, seed 2, kept the cubic at
    1.5 % and lost 15 points of test fit). Without that step the cubic wins the tie."""
    rmse = {None: 1.0, "poly": 0.5, 3: 0.5 * three_sets, 5: 0.3, 7: 0.2}
    structure, plain, coarser, asked = _bases_compared(monkeypatch, rmse)
    assert (structure.features, structure.feature_sets) == kept
    assert plain is not None and plain.features is None  # the rules still compare it with none
    assert (("partition", 5) in asked) == finer_searched
    if kept[0] == "partition":  # the coarser partitions it replaced, nearest first
        assert [c.feature_sets for c in coarser] == [5, 3]
        assert [t["sets"] for t in structure.report["partition_sets"]] == [3, 5, 7]
        assert asked.count(("partition", 5)) == 1  # refined once, not again after the loop
    else:
        assert coarser == []


def test_a_tied_partition_whose_finer_sets_do_not_pay_leaves_the_cubic(monkeypatch):
    rmse = {None: 1.0, "poly": 0.5, 3: 0.495, 5: 0.494, 7: 0.493}
    structure, _, coarser, asked = _bases_compared(monkeypatch, rmse)
    assert structure.features == "poly" and coarser == []
    assert ("partition", 7) in asked  # they were tried
    bases = structure.report["bases"]
    assert [(t["sets"], t["rmse"]) for t in bases[-1]["finer_sets"]] == [
        (3, 0.495), (5, 0.494), (7, 0.493)]  # none beat three sets by 2 %, nor the cubic
