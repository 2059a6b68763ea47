"""Structure selection: the fast linear free run equals the model's own simulate, and the
search finds the orders, delay and α of a known fractional ARX on its held-out free run."""

from __future__ import annotations

import copy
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


@pytest.mark.parametrize(("na", "nb", "nk"), [(2, 2, 1), (3, 1, 0)])
def test_a_long_tail_runs_by_fft_to_the_dense_solve(monkeypatch, na, nb, nk):
    """Issue 12: above DENSE_MAX the held-out run is FFT products (O(N) memory, where the dense
    system of a 1e5-sample recording needs 9 GiB), to the dense solve's numbers."""
    from torchfuzzy.identification import structure

    u, y = fractional_arx(400, 0.6, (-0.4, 0.1), (0.5, 0.25))
    u, y = u[None, :, None], y[None, :, None]
    dense = LinearFreeRun(u, y, 0.5, 250).rmse(na, (nb,), (nk,))
    monkeypatch.setattr(structure, "DENSE_MAX", 0)
    run = LinearFreeRun(u, y, 0.5, 250)
    assert run.dense == [False]
    assert run.rmse(na, (nb,), (nk,)) == pytest.approx(dense, rel=1e-10)


@pytest.mark.parametrize("span", [None, (3, 4)])
def test_the_fft_path_and_its_qr_factor_give_the_dense_numbers(monkeypatch, span):
    """Issue 12: on the FFT path the measured past's share is computed once per α and the least
    squares of every candidate inside ``span`` come from one QR factor; two recordings of
    different lengths (each its own group) and a candidate outside the span (its own solve)
    agree with the dense path."""
    from torchfuzzy.identification import structure

    u1, y1 = fractional_arx(400, 0.6, (-0.4, 0.1), (0.5, 0.25), seed=1)
    u2, y2 = fractional_arx(400, 0.6, (-0.4, 0.1), (0.5, 0.25), seed=2)
    u = torch.stack([u1, torch.cat([u2[:330], u2[329:330].expand(70)])])[..., None]
    y = torch.stack([y1, torch.cat([y2[:330], y2[329:330].expand(70)])])[..., None]
    args = (u, y, 0.5, (250, 260))
    candidates = [(2, (2,), (1,)), (3, (1,), (0,)), (1, (3,), (1,)), (4, (2,), (1,))]
    dense = [LinearFreeRun(*args, lengths=(400, 330)).rmse(*c) for c in candidates]
    monkeypatch.setattr(structure, "DENSE_MAX", 0)
    run = LinearFreeRun(*args, lengths=(400, 330), span=span)
    assert run.dense == [False, False] and (run.factor is None) == (span is None)
    assert run._theta(4, (2,), (1,)) is None  # na = 4 is outside the span: solved on its own
    fast = [run.rmse(*c) for c in candidates]
    assert fast == pytest.approx(dense, rel=1e-10)


@pytest.mark.parametrize("bias", [False, True])
def test_the_dense_path_takes_its_least_squares_from_the_qr_factor(bias):
    """A short recording's candidates inside the span solve from the span's QR factor and take
    their tail rows from its φ, to the numbers of building and solving each one's own; a
    candidate outside the span still solves its own."""
    u1, y1 = fractional_arx(400, 0.6, (-0.4, 0.1), (0.5, 0.25), seed=1)
    u2, y2 = fractional_arx(400, 0.6, (-0.4, 0.1), (0.5, 0.25), seed=2)
    u = torch.stack([u1, torch.cat([u2[:330], u2[329:330].expand(70)])])[..., None]
    y = torch.stack([y1, torch.cat([y2[:330], y2[329:330].expand(70)])])[..., None]
    args = (u, y, 0.5, (250, 260))
    candidates = [(2, (2,), (1,)), (3, (1,), (0,)), (1, (3,), (1,)), (3, (4,), (0,)),
                  (4, (2,), (1,))]
    own = LinearFreeRun(*args, lengths=(400, 330), bias=bias)
    run = LinearFreeRun(*args, lengths=(400, 330), span=(3, 4), bias=bias)
    assert run.dense == [True, True] and run.factor is not None and own.factor is None
    assert run._theta(2, (2,), (1,)) is not None and run._theta(4, (2,), (1,)) is None
    assert [run.rmse(*c) for c in candidates] == pytest.approx(
        [own.rmse(*c) for c in candidates], rel=1e-10
    )


@pytest.mark.parametrize("bias", [False, True])
def test_the_grid_scores_every_alpha_at_once_to_each_runs_numbers(bias):
    """The α grid scored in one batch (``_GridRuns``) gives every run's own RMSE: two recordings
    of different lengths (two groups), candidates at the span's edges, one too large for the
    rows (inf at every α), one outside the span (``None``: each run scores its own), and a
    diverging α (inf there only)."""
    from torchfuzzy.identification.structure import _GridRuns

    u1, y1 = fractional_arx(400, 0.6, (-0.4, 0.1), (0.5, 0.25), seed=1)
    u2, y2 = fractional_arx(400, 0.6, (-0.4, 0.1), (0.5, 0.25), seed=2)
    u = torch.stack([u1, torch.cat([u2[:330], u2[329:330].expand(70)])])[..., None]
    y = torch.stack([y1, torch.cat([y2[:330], y2[329:330].expand(70)])])[..., None]
    alphas = (1e-6, 0.3, 0.6, 1.4)
    runs = [
        LinearFreeRun(u, y, a, (250, 260), lengths=(400, 330), span=(3, 4), bias=bias)
        for a in alphas
    ]
    grid = _GridRuns(runs)
    assert grid.ok
    for c in [(2, (2,), (1,)), (3, (1,), (0,)), (1, (4,), (0,)), (3, (3,), (1,)), (1, (1,), (3,))]:
        assert grid.rmse(*c) == pytest.approx([r.rmse(*c) for r in runs], rel=1e-10)
    assert grid.rmse(4, (2,), (1,)) is None  # outside the span
    many = LinearFreeRun(u[:, :12], y[:, :12], 0.5, 6, span=(3, 4), bias=bias)
    assert _GridRuns([many, many]).rmse(3, (4,), (0,)) == [math.inf, math.inf]
    up, yp = _growing()
    diverging = [LinearFreeRun(up, yp, a, 30, span=(1, 2)) for a in (0.02, 1.0)]
    assert math.isinf(diverging[0].rmse(1, (1,), (1,)))
    scores = _GridRuns(diverging).rmse(1, (1,), (1,))
    assert scores == pytest.approx([r.rmse(1, (1,), (1,)) for r in diverging], rel=1e-10)


def test_the_grid_is_batched_only_where_every_run_has_its_factor_and_dense_tails(monkeypatch):
    from torchfuzzy.identification import structure

    u, y = fractional_arx(400, 0.6, (-0.4, 0.1), (0.5, 0.25))
    u, y = u[None, :, None], y[None, :, None]
    dense = [LinearFreeRun(u, y, a, 250, span=(2, 3)) for a in (0.3, 0.6)]
    assert structure._GridRuns(dense).ok
    assert not structure._GridRuns(dense[:1]).ok  # one α: nothing to batch
    assert not structure._GridRuns([LinearFreeRun(u, y, a, 250) for a in (0.3, 0.6)]).ok
    monkeypatch.setattr(structure, "DENSE_MAX", 0)
    fft = [LinearFreeRun(u, y, a, 250, span=(2, 3)) for a in (0.3, 0.6)]
    assert fft[0].dense == [False] and not structure._GridRuns(fft).ok


def test_the_search_chooses_as_each_run_scoring_its_own(monkeypatch):
    """search_structure with the grid batched chooses what it chose run by run, and every
    candidate's RMSE is the same to rounding."""
    from torchfuzzy.identification import structure

    u, y = fractional_arx(400, 0.6, (-0.4, 0.1), (0.5, 0.25))
    u, y = u[None, :, None], y[None, :, None] + 0.02 * torch.randn(
        1, 400, 1, generator=torch.Generator().manual_seed(0), dtype=torch.float64
    )
    kwargs = dict(na=None, nb=None, nk=None, alphas=alpha_grid((0.0, 1.5)), max_order=4)
    best, tried = search_structure(u, y, 300, **kwargs)
    monkeypatch.setattr(structure._GridRuns, "rmse", lambda self, *c: None)
    best_own, tried_own = search_structure(u, y, 300, **kwargs)
    assert (best.na, best.nb, best.nk) == (best_own.na, best_own.nb, best_own.nk)
    assert best.alpha == pytest.approx(best_own.alpha, rel=1e-9)
    assert [c.rmse for c in tried] == pytest.approx([c.rmse for c in tried_own], rel=1e-9)


def test_a_long_tail_is_scored_on_its_first_tail_max_samples(monkeypatch):
    """The FFT path scores the first TAIL_MAX samples of a tail, after the whole measured past:
    the same as a recording that ends there."""
    from torchfuzzy.identification import structure

    u, y = fractional_arx(400, 0.6, (-0.4, 0.1), (0.5, 0.25))
    u, y = u[None, :, None], y[None, :, None]
    short = LinearFreeRun(u[:, :310], y[:, :310], 0.5, 250).rmse(2, (2,), (1,))
    monkeypatch.setattr(structure, "DENSE_MAX", 0)
    monkeypatch.setattr(structure, "TAIL_MAX", 60)
    capped = LinearFreeRun(u, y, 0.5, 250, span=(2, 3)).rmse(2, (2,), (1,))
    assert capped == pytest.approx(short, rel=1e-10)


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
    # The system starts at rest at zero: offset="auto" finds that its units' zero is exact (the
    # default, around the training means, carries the decaying Δ^α of the means' offset).
    model, history = identify(u, y, max_order=4, max_delay=2, offset="auto", progress=False)
    assert history.structure["offset"] == "none"
    assert model.na >= 2 and model.nb[0] >= 2
    assert history.structure["best"]["na"] == model.na
    assert abs(model.alpha.item() - 0.7) < 0.01
    assert model.n_rules == 1  # a linear system: more rules do not pay on the held-out free run


def test_every_candidate_diverging_is_one_clear_error():
    u, y = _growing(80)
    with pytest.raises(ValueError, match=r"every one of the .* candidate structures diverges"):
        identify(u, y, na=1, nb=1, nk=1, alpha_bounds=(0.0, 0.05), offset="none", bias=False,
                 progress=False)


def _integer_arx_at_a_level(n: int = 400, level: float = 100.0, noise: float = 0.0):
    """y(k) = 0.8 y(k-1) + 0.5 u(k-1) around ``level``, random ±1 input: the best fractional
    model is α → 0, and with no operating point its output sits far from zero."""
    g = torch.Generator().manual_seed(0)
    u = torch.sign(torch.randn(n, generator=g, dtype=torch.float64))
    y = torch.zeros(n, dtype=torch.float64)
    for k in range(1, n):
        y[k] = 0.8 * y[k - 1] + 0.5 * u[k - 1]
    y = y + level + noise * torch.randn(n, generator=g, dtype=torch.float64)
    return u[None, :, None], y[None, :, None]


def test_the_grid_holds_an_integer_order_arx_even_far_from_zero():
    """Δ^α of a level of 100 decays like 100·k^(-α): at α = 0.0015 (the grid's old first point)
    the free run misses the true ARX by ~9 in RMSE; the grid reaches α ≈ 1e-6, where the search
    finds the system to ~1 % of its unit input."""
    u, y = _integer_arx_at_a_level()
    grid = alpha_grid((0.0, 1.5))
    assert grid[0] <= 1e-5 and grid == sorted(grid)
    assert LinearFreeRun(u, y, 0.0015, 300).rmse(1, (1,), (1,)) > 1.0
    best, _ = search_structure(u, y, 300, na=None, nb=None, nk=None, alphas=grid,
                               max_order=3, max_delay=1)
    assert best.alpha < 1e-5 and best.rmse < 0.05


def test_a_start_outside_the_raw_alpha_box_can_still_take_steps():
    """The box keeps raw α off the saturated sigmoid, but a start already further out (α near
    0 from the structure search) stays inside its bounds: projecting it would move α at every
    trial point, and the simulation stage could then never accept a step on θ."""
    from torchfuzzy.identification.objective import RAW_ALPHA_BOX, Packer

    m = FractionalTSModel(1, 1, 1, 1, alpha=1.5e-6).double()
    packer = Packer(m, ["gl.raw_alpha"])
    start = packer.flat()
    lo, hi = packer.bounds(start)
    assert bool((lo <= start).all() and (start <= hi).all())
    assert float(lo[0]) == float(start[0]) < -RAW_ALPHA_BOX and float(hi[0]) == RAW_ALPHA_BOX

    u, y = _integer_arx_at_a_level(noise=0.05)
    _, history = identify(u, y, na=1, nb=1, nk=1, alpha0=1.5e-6, rules=1, offset="none",
                          guard=False, progress=False, sim_max_iter=5)
    sim = [r for r in history.records if r["stage"] == "simulation" and "accepted" in r]
    assert sim and sim[0]["accepted"]


def test_alpha_profile_reports_the_free_run_beside_the_one_step_cost():
    """Noise-free fractional ARX: with θ re-solved at each α, both profiles vanish at the true
    order, and the free run over the held-out rows reproduces the data there."""
    from torchfuzzy.identification import alpha_profile

    u, y = fractional_arx(400, 0.6, (-0.4, 0.1), (0.5, 0.25))
    u, y = u[None, :, None], y[None, :, None]
    m = FractionalTSModel(1, 2, 2, 1, alpha=0.5).double()
    m.fit_standardization(u, y)
    m.set_rules(torch.zeros(1, 4, dtype=torch.float64), 1.0)
    profile = alpha_profile(m, u, y, [0.4, 0.5, 0.6, 0.7, 0.8])
    assert [set(r) for r in profile] == [{"alpha", "fit", "holdout", "free_run"}] * 5
    best = min(profile, key=lambda r: r["free_run"])
    assert best["alpha"] == 0.6 and best["free_run"] < 1e-14
    assert min(profile, key=lambda r: r["holdout"])["alpha"] == 0.6
    assert all(r["free_run"] > 1e-8 for r in profile if r["alpha"] != 0.6)


def test_on_long_data_the_alpha_profile_scores_held_out_windows(monkeypatch):
    """Beyond AUTO_MIN_ROWS fitted rows the profile's free run is the held-out windows' (each
    after its whole measured past), as the fit scores them: still exact at the true order."""
    from torchfuzzy.identification import alpha_profile, simulation
    from torchfuzzy.identification.run import TrainingData

    u, y = fractional_arx(400, 0.6, (-0.4, 0.1), (0.5, 0.25))
    u, y = u[None, :, None], y[None, :, None]
    m = FractionalTSModel(1, 2, 2, 1, alpha=0.5).double()
    m.fit_standardization(u, y)
    m.set_rules(torch.zeros(1, 4, dtype=torch.float64), 1.0)
    whole = alpha_profile(m, u, y, [0.4, 0.8])
    monkeypatch.setattr(simulation, "AUTO_MIN_ROWS", 100)
    monkeypatch.setattr(simulation, "AUTO_WIDTH", 20)
    profile = alpha_profile(m, u, y, [0.4, 0.6, 0.8])
    assert profile[1]["free_run"] < 1e-14
    assert [r["free_run"] for r in (profile[0], profile[2])] != [r["free_run"] for r in whole]
    probe = copy.deepcopy(m)
    probe.alpha = 0.8
    n_fit = round(398 * 0.75)
    probe.fit_consequents(u[:, : 2 + n_fit], y[:, : 2 + n_fit], ridge=1e-8)
    data = TrainingData(u, y, n_fit, 2)
    with torch.no_grad():
        r = simulation.WindowedResidual(probe)(u, y, *simulation.long_held_out(data))
    assert profile[2]["free_run"] == pytest.approx(float(r.square().mean()), rel=1e-8)


def test_runs_sharing_the_signals_spectra_give_the_same_numbers(monkeypatch):
    """Issue 12: on the FFT path runs at several α over the same signals share their spectra
    (the α refinement transforms only the weights); Δ^α, the weights and every RMSE are the
    same, bit for bit, as each run's own transforms."""
    from torchfuzzy.identification import structure

    u, y = fractional_arx(400, 0.6, (-0.4, 0.1), (0.5, 0.25))
    u, y = u[None, :, None], y[None, :, None]
    monkeypatch.setattr(structure, "DENSE_MAX", 0)
    spectra: dict = {}
    for alpha in (0.3, 0.55, 0.9):
        own = LinearFreeRun(u, y, alpha, 250)
        shared = LinearFreeRun(u, y, alpha, 250, spectra=spectra)
        assert torch.equal(own.dy, shared.dy) and torch.equal(own.du, shared.du)
        assert torch.equal(own.w, shared.w)
        for c in [(2, (2,), (1,)), (3, (1,), (0,))]:
            assert own.rmse(*c) == shared.rmse(*c)
    assert len(spectra) == 1  # one spectrum of (y, u), computed by the first run


def test_the_alpha_refinement_reuses_the_runs_of_orders_it_met_to_the_same_search(monkeypatch):
    """Issue 12: the refined structures mostly walk the same golden-section orders; on the FFT
    path each order's run (its transforms) is built once and reused, to the same candidates."""
    from torchfuzzy.identification import structure

    u, y = fractional_arx(400, 0.6, (-0.4, 0.1), (0.5, 0.25))
    u, y = u[None, :, None], y[None, :, None]
    monkeypatch.setattr(structure, "DENSE_MAX", 0)
    built = []
    init = LinearFreeRun.__init__

    def counting(self, *args, **kwargs):
        built.append(args[2])
        init(self, *args, **kwargs)

    monkeypatch.setattr(LinearFreeRun, "__init__", counting)
    kw = dict(na=None, nb=None, nk=(1,), alphas=alpha_grid((0.0, 1.5)), max_order=3)
    best, tried = search_structure(u, y, 300, **kw)
    reused = len(built)
    monkeypatch.setattr(structure, "REFINE_KEEP", 0)
    built.clear()
    best_again, tried_again = search_structure(u, y, 300, **kw)
    assert tried == tried_again and best == best_again
    assert reused < len(built)  # some orders were met again


@pytest.mark.parametrize(("na", "rows"), [(1, 1), (3, 2)])
def test_the_dense_run_solves_the_tails_recursion(na, rows):
    """The dense run's windows of g are the Toeplitz matrices of the feedback: its answer is the
    tail's recursion ŷ(k) = c(k) + Σ_{d>=1} g(d) ŷ(k-d), run step by step over the measured past
    and the tail, to rounding."""
    from torchfuzzy.functional import gl_weights
    from torchfuzzy.identification.structure import _dense_run, _feedback

    g_ = torch.Generator().manual_seed(na)
    T, t0 = 60, 35
    w = gl_weights(0.7, T + 1, dtype=torch.float64)
    g = _feedback(0.3 * torch.randn(na + 2, generator=g_, dtype=torch.float64), w, na, T + 1)
    assert g[0].item() == 0.0
    c = torch.randn(rows, T - t0, generator=g_, dtype=torch.float64)
    past = torch.randn(rows, t0, generator=g_, dtype=torch.float64)
    y = torch.cat([past, torch.zeros_like(c)], dim=-1)
    for k in range(t0, T):  # the recursion, one step at a time
        y[:, k] = c[:, k - t0] + (y[:, :k] * g[1 : k + 1].flip(0)).sum(-1)
    assert torch.allclose(_dense_run(g, c, past), y[:, t0:], rtol=1e-12, atol=1e-12)
    assert _dense_run(g, c[:, :0], past).shape == (rows, 0)


def test_with_a_constant_term_the_search_fits_an_affine_plant():
    """bias=True adds a constant to every candidate's least squares and to its free run: an
    ARX with a constant, recorded away from its equilibrium, is then run without error over
    the held-out tail and one tail earlier; without the constant it is not."""
    g = torch.Generator().manual_seed(3)
    n = 400
    u = torch.randn(1, n, 1, generator=g, dtype=torch.float64)
    y = torch.zeros(1, n, 1, dtype=torch.float64)
    for k in range(1, n):
        y[0, k, 0] = 0.9 * y[0, k - 1, 0] + 0.5 * u[0, k - 1, 0] + 0.4  # equilibrium 4 at u = 0
    u, y = u - u.mean(), y - y.mean()
    with_c = LinearFreeRun(u, y, 1e-6, 300, bias=True).rmse(1, (1,), (1,))
    without = LinearFreeRun(u, y, 1e-6, 300).rmse(1, (1,), (1,))
    assert with_c < 1e-4 < 0.1 < without
    best, _ = search_structure(
        u, y, 300, na=None, nb=None, nk=None, alphas=[1e-6, 0.3], max_order=2, max_delay=1,
        bias=True,
    )
    assert best.rmse < 1e-4  # (several structures hold the plant exactly)
    assert best.earlier < 1e-4 and best.to_dict()["earlier_rmse"] == best.earlier


def _scripted_runs(monkeypatch, tail: dict[int, float], earlier: dict[int, float],
                   tail_start: int = 300) -> None:
    """LinearFreeRun.rmse by na: ``tail`` on the held-out tail (from ``tail_start``),
    ``earlier`` one tail earlier (any other start: the recording cut at ``tail_start``)."""

    def rmse(self, na, nb, nk):
        return (tail if self.first_start == tail_start else earlier)[na]

    monkeypatch.setattr(LinearFreeRun, "rmse", rmse)


def test_a_candidate_that_diverges_one_tail_earlier_is_out(monkeypatch):
    """Fitted on the rows before one tail earlier, na = 2 diverges over that tail: however well
    it runs over the held-out tail, it is not chosen (a knife-edge order, on the brink of
    instability, wins one tail by trimming its level to it)."""
    u, y = torch.zeros(1, 400, 1, dtype=torch.float64), torch.randn(1, 400, 1, dtype=torch.float64)
    kw = dict(na=None, nb=(1,), nk=(1,), alphas=[0.5], max_order=2, refine=0)
    _scripted_runs(monkeypatch, {1: 1.0, 2: 0.5}, {1: 1.0, 2: math.inf})
    best, tried = search_structure(u, y, 300, **kw)
    assert best.na == 1 and [c.rmse for c in tried] == [1.0, math.inf]
    assert [c.tail for c in tried] == [1.0, 0.5]
    # where every candidate diverges one tail earlier, the tail alone decides
    _scripted_runs(monkeypatch, {1: 1.0, 2: 0.5}, {1: math.inf, 2: math.inf})
    best, tried = search_structure(u, y, 300, **kw)
    assert best.na == 2 and best.rmse == 0.5 and [c.earlier for c in tried] == [math.inf] * 2
    # a recording shorter than two tails (130 samples before a tail of 270) has no earlier tail:
    # nothing is run there, and the tail decides
    _scripted_runs(monkeypatch, {1: 1.0, 2: 0.5}, {1: 1.0, 2: math.inf}, tail_start=130)
    best, tried = search_structure(u, y, 130, **kw)
    assert best.na == 2 and all(c.earlier is None for c in tried)


def test_alpha_bracket_reaches_the_upper_bound_beyond_the_grid():
    from torchfuzzy.identification.structure import alpha_bracket

    grid = [0.1, 0.2, 0.3]
    assert alpha_bracket(grid, 0.2, (0.0, 0.5)) == (0.1, 0.3)
    assert alpha_bracket(grid, 0.1, (0.0, 0.5)) == (0.1, 0.2)  # the first point: the bound's
    assert alpha_bracket(grid, 0.3, None) == (0.2, 0.3)
    lo, hi = alpha_bracket(grid, 0.3, (0.0, 0.5))
    assert lo == 0.2 and hi == pytest.approx(0.5 - 5e-7, abs=1e-15)


def test_an_order_between_the_grids_last_point_and_the_bound_is_found():
    """The grid stops at 14/15 of alpha_bounds: with bounds (0, 0.75) its last point is 0.7,
    and a true α of 0.73 was out of the refinement's reach (it stopped at 0.7, reported at the
    grid's end)."""
    u, y = fractional_arx(400, 0.73, (-0.4, 0.1), (0.5, 0.25))
    u, y = u[None, :, None], y[None, :, None]
    s = Settings(na=2, nb=2, nk=1, alpha_bounds=(0.0, 0.75))
    assert alpha_grid(s.alpha_bounds)[-1] == pytest.approx(0.7)
    found = choose_structure(s, u, y, 300)
    assert found.alpha0 == pytest.approx(0.73, abs=2e-3)
    assert found.report["best"]["rmse"] < 1e-3 and not found.report["alpha_at_grid_end"]
    # where the held-out RMSE still falls at the bound, the report says so
    edge = choose_structure(Settings(na=2, nb=2, nk=1, alpha_bounds=(0.0, 0.72)), u, y, 300)
    assert edge.alpha0 > 0.71 and edge.report["alpha_at_grid_end"]
