"""Faults: damaged checkpoints, diverging optimiser steps, divergent simulations, ill-conditioned
least squares, and write failures of the command line.

The contract under test: a clear, typed error (or a warning and a sane fallback), nothing on disk
overwritten or left half-written, and a returned model that is never NaN.
"""

from __future__ import annotations

import contextlib
import errno
import io
import math
import os
import warnings
from pathlib import Path

import pytest
import torch

from torchfuzzy import (
    FractionalTSModel,
    IllConditionedWarning,
    SimulationDivergedError,
    TSConsequent,
    academic_example,
    evaluate,
    identify,
    solve_consequents,
)
from torchfuzzy.cli import main
from torchfuzzy.optim import levenberg_marquardt

F64 = torch.float64
SMALL = {"na": 2, "nb": 2, "nk": 1, "alpha0": 0.5, "rules": 2, "max_iter": 1, "sim_max_iter": 0,
         "focus": "prediction", "offset": "none", "guard": False}


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A saved model and an identification checkpoint of a tiny fit."""
    d = tmp_path_factory.mktemp("ckpt")
    u, y, _ = academic_example(120, seed=1)
    model, _ = identify(u, y, **SMALL, checkpoint=d / "fit.ckpt", progress=False)
    model.save(d / "model.pt")
    return {"model": d / "model.pt", "ckpt": d / "fit.ckpt", "dir": d}


def _damage(src: Path, how: str, dst: Path) -> Path:
    data = src.read_bytes()
    damaged = {
        "truncated": data[: len(data) // 2],
        "bit_flips": data[:64] + bytes(b ^ 0xFF for b in data[64:512]) + data[512:],
        "garbage": b"this is not a checkpoint\n" * 8,
        "empty": b"",
    }[how]
    dst.write_bytes(damaged)
    return dst


DAMAGE = ["truncated", "bit_flips", "garbage", "empty"]


# -- checkpoints ---------------------------------------------------------------------------------
@pytest.mark.parametrize("how", DAMAGE)
def test_model_load_rejects_a_damaged_file(files, how, tmp_path) -> None:
    bad = _damage(files["model"], how, tmp_path / f"{how}.pt")
    before = bad.read_bytes()
    with pytest.raises(ValueError, match="not a FractionalTSModel checkpoint") as info:
        FractionalTSModel.load(bad)
    assert str(bad) in str(info.value)
    assert bad.read_bytes() == before


def test_model_load_rejects_an_identification_checkpoint(files) -> None:
    before = files["ckpt"].read_bytes()
    with pytest.raises(ValueError, match="no format tag"):
        FractionalTSModel.load(files["ckpt"])
    assert files["ckpt"].read_bytes() == before


def test_model_load_of_a_missing_file_is_file_not_found(tmp_path) -> None:
    with pytest.raises(FileNotFoundError):
        FractionalTSModel.load(tmp_path / "missing.pt")


def _inconsistent_model_file(files, tmp_path) -> Path:
    """A checkpoint whose settings describe another configuration than its tensors."""
    obj = torch.load(files["model"], weights_only=True)
    obj["settings"]["na"] = 3  # the state holds θ for na = 2
    path = tmp_path / "inconsistent.pt"
    torch.save(obj, path)
    return path


def test_model_load_of_another_configuration_fails_without_touching_the_file(
    files, tmp_path
) -> None:
    path = _inconsistent_model_file(files, tmp_path)
    before = path.read_bytes()
    with pytest.raises(Exception, match="theta"):
        FractionalTSModel.load(path)
    assert path.read_bytes() == before


def test_model_load_of_another_configuration_is_a_value_error(files, tmp_path) -> None:
    with pytest.raises(ValueError, match=r"configuration|settings"):
        FractionalTSModel.load(_inconsistent_model_file(files, tmp_path))


@pytest.mark.parametrize("how", [*DAMAGE, "model_file"])
def test_resume_rejects_a_damaged_checkpoint_and_keeps_it(files, how, tmp_path) -> None:
    if how == "model_file":
        bad = tmp_path / "model.pt"
        bad.write_bytes(files["model"].read_bytes())
    else:
        bad = _damage(files["ckpt"], how, tmp_path / f"{how}.ckpt")
    before = bad.read_bytes()
    u, y, _ = academic_example(120, seed=1)
    with pytest.raises(ValueError, match="checkpoint") as info:
        # Resuming into the same file is the usual call: a failed load must not overwrite it.
        identify(u, y, resume=bad, checkpoint=bad, progress=False)
    assert str(bad) in str(info.value)
    assert bad.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [bad.name]  # no temporary file left


def test_resume_of_a_missing_checkpoint_is_file_not_found(tmp_path) -> None:
    u, y, _ = academic_example(120, seed=1)
    with pytest.raises(FileNotFoundError):
        identify(u, y, resume=tmp_path / "missing.ckpt", progress=False)


def _two_input_data() -> tuple[torch.Tensor, torch.Tensor]:
    u, y, _ = academic_example(120, seed=1)
    return torch.stack([u, u * u], dim=-1), y


def test_resume_with_data_of_another_configuration_keeps_the_checkpoint(files) -> None:
    before = files["ckpt"].read_bytes()
    with pytest.raises(ValueError, match="input"):
        identify(*_two_input_data(), resume=files["ckpt"], checkpoint=files["ckpt"])
    assert files["ckpt"].read_bytes() == before


def test_resume_with_data_of_another_configuration_is_a_value_error(files) -> None:
    with pytest.raises(ValueError, match="input"):
        identify(*_two_input_data(), resume=files["ckpt"], progress=False)


# -- optimiser steps that produce NaN/Inf --------------------------------------------------------
def test_lm_rejects_trial_steps_into_a_nan_region() -> None:
    t = torch.linspace(0.0, 1.0, 20, dtype=F64)
    tried: list[float] = []

    def fn(p: torch.Tensor) -> torch.Tensor:
        try:  # plain evaluations only; jacfwd's wrapped tensors refuse .item()
            tried.append(p.detach()[0].item())
        except RuntimeError:
            pass
        r = torch.exp(-p[0] * t) - torch.exp(-2.0 * t)  # the optimum p = 2 is out of reach
        return r + torch.sqrt(1.0 - p[0])  # NaN for p > 1

    res = levenberg_marquardt(fn, torch.tensor([0.2], dtype=F64), max_iter=30, lam=1e-6)
    assert any(p > 1.0 for p in tried), "no trial step entered the NaN region"
    assert bool(torch.isfinite(res.params).all()) and float(res.params[0]) <= 1.0
    assert math.isfinite(res.cost)
    costs = [h["cost"] for h in res.history if h["accepted"]]
    assert all(math.isfinite(c) for c in costs)
    assert costs == sorted(costs, reverse=True)  # accepted steps only ever lower J


def test_lm_stops_at_a_non_finite_jacobian_with_a_warning() -> None:
    def fn(p: torch.Tensor) -> torch.Tensor:  # finite at 0, infinite slope there
        return torch.sqrt(p.abs()) * torch.ones(3, dtype=p.dtype) - 1.0

    p0 = torch.tensor([0.0], dtype=F64)
    with pytest.warns(RuntimeWarning, match="non-finite Jacobian"):
        res = levenberg_marquardt(fn, p0, max_iter=5)
    assert res.reason == "nonfinite_jacobian"
    assert torch.equal(res.params, p0)


def test_lm_non_finite_start_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="starting point is not finite"):
        levenberg_marquardt(lambda p: torch.log(p - 1.0), torch.tensor([0.5], dtype=F64))


@pytest.mark.parametrize("solver", ["adam", "lm"])
def test_identify_survives_diverging_steps(solver) -> None:
    """Adam with a huge step size, and LM whose trial points diverge in free run: every
    non-finite step is rejected and the returned model is finite."""
    u, y, _ = academic_example(160, seed=3)
    settings = {"lr": 50.0} if solver == "adam" else {"alpha0": 1.4}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        model, history = identify(
            u,
            y,
            na=2,
            nb=2,
            rules=2,
            max_iter=3,
            sim_max_iter=3,
            solver=solver,
            sim_solver=solver,
            focus="simulation",
            progress=False,
            **settings,
        )
    for name, p in model.named_parameters():
        assert bool(torch.isfinite(p).all()), name
    assert all(math.isfinite(r["cost"]) for r in history.records)
    assert set(history.stop_reasons) >= {"prediction"}
    with torch.no_grad():
        assert bool(torch.isfinite(model(u, y)).all())


# -- divergent simulation ------------------------------------------------------------------------
def _unstable_model(gain: float) -> FractionalTSModel:
    m = FractionalTSModel(1, na=1, nb=1, n_rules=1, alpha=0.5)
    return m.set_rules(torch.zeros(1, 2, dtype=F64), 1.0, theta=torch.tensor([[gain, 1.0]]))


def test_divergence_is_reported_at_the_first_step_past_the_bound() -> None:
    u = torch.randn(300, generator=torch.Generator().manual_seed(0), dtype=F64)
    m = _unstable_model(3.0).fit_standardization(u, u)
    lo, hi = m.y_range.tolist()
    centre, bound = 0.5 * (lo + hi), 100.0 * 0.5 * (hi - lo)
    with torch.no_grad():
        free = m.simulate(u, divergence_factor=None)[0, :, 0]
    first = int(((free - centre).abs() > bound).nonzero()[0, 0])
    with pytest.raises(SimulationDivergedError, match=f"diverged at step {first} ") as info:
        m.simulate(u)
    err = info.value
    assert (err.step, err.experiment) == (first, 0)
    assert err.value == pytest.approx(float(free[first])) and err.bound == pytest.approx(bound)


def test_non_finite_divergence_is_reported_without_a_training_range() -> None:
    u = torch.ones(400, dtype=F64)
    m = _unstable_model(30.0)  # y_range unknown: only non-finite outputs are checked
    with pytest.raises(SimulationDivergedError) as info:
        m.simulate(u, block_size=1000)
    err = info.value
    assert not math.isfinite(err.value) and err.bound == math.inf
    with torch.no_grad():  # everything before the reported step is finite
        before = _unstable_model(30.0).simulate(u[: err.step], block_size=1000)
    assert bool(torch.isfinite(before).all())


def test_evaluate_reports_divergence_instead_of_raising() -> None:
    u = torch.randn(200, generator=torch.Generator().manual_seed(0), dtype=F64)
    m = _unstable_model(3.0).fit_standardization(u, u)
    with pytest.raises(SimulationDivergedError) as info:
        m.simulate(u[1:100], u[:1], u[:1])
    metrics, signals = evaluate(m, u, u, 100)
    sim = metrics["train"]["simulation"]
    assert sim["diverged"] is True and sim["diverged_at_step"] == info.value.step
    assert sim["mse"] is None and sim["fit"] is None
    assert metrics["test"]["simulation"]["diverged"] is True
    assert math.isfinite(metrics["train"]["prediction"]["mse"])
    assert bool(torch.isnan(signals["simulation"][0, 1:, 0]).all())


# -- ill-conditioned least squares ---------------------------------------------------------------
def _ls_problem(kind: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    N, p, n = 50, 3, 2
    phi = torch.randn(1, N, p, generator=g, dtype=F64)
    mu = torch.softmax(torch.randn(1, N, n, generator=g, dtype=F64), -1)
    y = torch.randn(1, N, 1, generator=g, dtype=F64)
    if kind == "collinear_regressors":
        phi[..., 2] = 2.0 * phi[..., 0]
    elif kind == "indistinguishable_rules":
        mu = torch.full_like(mu, 0.5)
    elif kind == "rule_with_fewer_samples_than_parameters":
        mu = torch.zeros_like(mu)
        mu[..., 0] = 1.0
        mu[0, :2] = torch.tensor([0.0, 1.0], dtype=F64)  # rule 2: 2 samples, 3 parameters
    elif kind == "constant_input":
        phi[..., 1:] = 1.0
    return phi, mu, y


def _design(phi: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
    ph, m = phi.reshape(-1, phi.shape[-1]), mu.reshape(-1, mu.shape[-1])
    return (m[:, :, None] * ph[:, None, :]).reshape(ph.shape[0], -1)


KINDS = [
    "collinear_regressors",
    "indistinguishable_rules",
    "rule_with_fewer_samples_than_parameters",
    "constant_input",
]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("ridge", [0.0, 1e-10])
def test_ill_conditioned_ls_falls_back_sanely(kind, ridge) -> None:
    phi, mu, y = _ls_problem(kind)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        theta = solve_consequents(phi, mu, y, ridge=ridge)
    ill = [w for w in caught if issubclass(w.category, IllConditionedWarning)]
    if ridge == 0.0:  # rank-deficient normal equations: the lstsq fallback, announced
        assert ill, "no IllConditionedWarning for a rank-deficient problem"
        assert "lstsq" in str(ill[0].message)
    assert bool(torch.isfinite(theta).all())
    X, t = _design(phi, mu), y.reshape(-1)
    best = torch.linalg.lstsq(X, t[:, None], driver="gelsd").solution[:, 0]
    r_theta = float((t - X @ theta.reshape(-1)).norm())
    r_best = float((t - X @ best).norm())
    assert r_theta <= r_best * (1 + 1e-6) + 1e-9  # as good as the least-squares optimum
    assert float(theta.norm()) <= 10.0 * float(best.norm()) + 1.0  # not an exploding solution


def test_identify_on_a_constant_input_says_so_instead_of_fitting() -> None:
    """Issue 16: a constant input once gave a fit of -223 793 % with exit 0; it has no effect to
    estimate, so it is refused by name."""
    u = torch.ones(100, dtype=F64)
    y = torch.sin(0.3 * torch.arange(100, dtype=F64))
    with pytest.raises(ValueError, match=r"input 1 does not vary on the training data"):
        identify(u, y, na=1, nb=2, rules=2, max_iter=1, sim_max_iter=1, progress=False)


def test_fewer_equations_than_unknowns_warns_and_fits_the_data() -> None:
    phi, mu, y = _ls_problem("well_posed")  # full row rank: the data can be met exactly
    with pytest.warns(IllConditionedWarning, match="5 equations for 6 unknowns"):
        theta = solve_consequents(phi[:, :5], mu[:, :5], y[:, :5], ridge=0.0)
    assert bool(torch.isfinite(theta).all())
    # Underdetermined and consistent: the (minimum-norm) solution reproduces the data.
    y_hat = TSConsequent(theta.shape[0], theta.shape[1]).load_solution(theta)(phi[:, :5], mu[:, :5])
    torch.testing.assert_close(y_hat, y[:, :5], rtol=0, atol=1e-8)
    u, yy, _ = academic_example(40, seed=1)
    with pytest.raises(ValueError, match="rules=30 needs"):
        identify(u, yy, rules=30, progress=False)


# -- the command line: output directories and write failures -------------------------------------
FIT = [
    "--na",
    "2",
    "--nb",
    "2",
    "--rules",
    "2",
    "--max-iter",
    "1",
    "--sim-max-iter",
    "1",
    "--no-plots",
    "--no-baselines",
]


def _one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("torchfuzzy: error: "), err
    return err[0]


def _leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.rglob("*")) if out.exists() else []


def test_cli_output_under_a_regular_file(data_csv, tmp_path, capsys) -> None:
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("x")
    assert main(["fit", str(data_csv), "--out", str(blocker / "run"), *FIT]) == 2
    assert f"{blocker} is not a directory" in _one_error_line(capsys)
    assert blocker.read_text() == "x"


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root ignores modes")
def test_cli_read_only_output_directory(data_csv, tmp_path, capsys) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert main(["fit", str(data_csv), "--out", str(ro / "run"), *FIT]) == 2
        assert "Permission denied" in _one_error_line(capsys)
        assert _leftovers(ro) == []
    finally:
        ro.chmod(0o755)


def test_cli_missing_output_directory_is_created(data_csv, tmp_path, capsys) -> None:
    out = tmp_path / "a" / "b" / "run"
    assert main(["fit", str(data_csv), "--out", str(out), *FIT]) == 0
    assert {"metrics.json", "model.pt", "history.json"} <= set(_leftovers(out))
    assert not [n for n in _leftovers(out) if "tmp" in n]


@pytest.fixture(scope="module")
def disk_full_run(data_csv, tmp_path_factory) -> tuple[int, str, Path]:
    """``fit`` while torch.save writes half a file and then fails with ENOSPC."""
    real_save = torch.save

    def full_disk_save(obj, f, *args, **kwargs):
        if isinstance(f, (str, os.PathLike)):
            Path(f).write_bytes(b"PK\x03\x04 half a zip")
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_save(obj, f, *args, **kwargs)

    out = tmp_path_factory.mktemp("full") / "run"
    err = io.StringIO()  # capsys is function-scoped: capture stderr by hand
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stderr(err):
        mp.setattr(torch, "save", full_disk_save)
        code = main(["fit", str(data_csv), "--out", str(out), *FIT])
    return code, err.getvalue(), out


def test_cli_disk_full_is_one_line_and_exit_2(disk_full_run) -> None:
    code, err, out = disk_full_run
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("torchfuzzy: error: "), err
    assert "No space left on device" in lines[0]
    assert "metrics.json" not in _leftovers(out) and "model.pt" not in _leftovers(out)


def test_cli_disk_full_leaves_no_temporary_file(disk_full_run) -> None:
    _, _, out = disk_full_run
    assert not [n for n in _leftovers(out) if ".tmp" in n], _leftovers(out)


def test_cli_failing_rename_leaves_nothing(data_csv, tmp_path, capsys, monkeypatch) -> None:
    def no_rename(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device")

    out = tmp_path / "run"
    monkeypatch.setattr(os, "replace", no_rename)
    assert main(["fit", str(data_csv), "--out", str(out), *FIT]) == 2
    assert "No space left on device" in _one_error_line(capsys)
    assert _leftovers(out) == []
