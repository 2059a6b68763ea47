"""Checkpoints: interrupted fits resume bit-identically; foreign or damaged files are refused."""

from __future__ import annotations

import pytest
import torch

from torchfuzzy import (
    fractional_hammerstein,
    identify,
)

from .ident_helpers import (
    FULL,
    SMALL,
    Interrupt,
    assert_same_state,
    interrupt_at,
    trace,
)


# -- checkpoint and resume -----------------------------------------------------------------------
@pytest.mark.parametrize(("stage", "iteration"), [("prediction", 3), ("simulation", 2)])
def test_resume_after_interruption_is_bit_identical(data, full_fit, tmp_path, stage, iteration):
    model, history = full_fit
    ckpt = tmp_path / "ckpt.pt"
    with pytest.raises(Interrupt):
        identify(*data, **FULL, checkpoint=ckpt, callback=interrupt_at(stage, iteration))
    assert ckpt.is_file()
    resumed, resumed_history = identify(*data, resume=ckpt, progress=False)
    assert_same_state(model, resumed)
    assert trace(resumed_history) == trace(history)
    assert resumed_history.stop_reasons == history.stop_reasons


def test_resume_from_the_iteration_where_rel_tol_stops(data, tmp_path):
    settings = {**SMALL, "rules": 3, "max_iter": 8, "focus": "prediction", "rel_tol": 5e-3,
                "patience": 100}
    model, history = identify(*data, **settings)
    assert history.stop_reasons["prediction"] == "rel_tol"
    last = history.records[-1]["iteration"]
    ckpt = tmp_path / "ckpt.pt"
    with pytest.raises(Interrupt):
        identify(*data, **settings, checkpoint=ckpt, callback=interrupt_at("prediction", last))
    resumed, resumed_history = identify(*data, resume=ckpt, progress=False)
    assert trace(resumed_history) == trace(history)
    assert_same_state(model, resumed)


def test_resume_rejects_files_that_are_not_checkpoints(data, tmp_path):
    ckpt = tmp_path / "ckpt.pt"
    identify(*data, **SMALL, rules=1, max_iter=1, focus="prediction", checkpoint=ckpt)
    raw = ckpt.read_bytes()
    (tmp_path / "truncated.pt").write_bytes(raw[: len(raw) // 2])
    (tmp_path / "garbage.pt").write_bytes(b"\x00not a checkpoint" * 10)
    torch.save({"a": torch.ones(2)}, tmp_path / "other.pt")
    obj = torch.load(ckpt, weights_only=False)
    obj["version"] = 999
    torch.save(obj, tmp_path / "future.pt")
    for name, match in [("truncated.pt", "not an identification checkpoint: torch.load raised"),
                        ("garbage.pt", "not an identification checkpoint: torch.load raised"),
                        ("other.pt", "not an identification checkpoint"),
                        ("future.pt", "version 999")]:
        with pytest.raises(ValueError, match=match):
            identify(*data, resume=tmp_path / name, progress=False)
    with pytest.raises(FileNotFoundError):
        identify(*data, resume=tmp_path / "missing.pt", progress=False)
    # The intact file still resumes (to a finished fit).
    model, _ = identify(*data, resume=ckpt, progress=False)
    assert model.n_rules == 1




def test_resume_with_the_default_pipeline_is_bit_identical(data, tmp_path):
    """Structure search, operating point and guard: an interrupted default fit resumes to the
    same model and history."""
    u, y = data
    settings = {"max_order": 3, "max_delay": 1, "rules": 2, "max_iter": 4, "sim_max_iter": 3,
                "rel_tol": 0.0, "patience": 100, "progress": False}
    model, history = identify(u + 5.0, y + 40.0, **settings)
    ckpt = tmp_path / "ckpt.pt"
    for stage, iteration in (("prediction", 2), ("simulation", 1)):
        with pytest.raises(Interrupt):
            identify(u + 5.0, y + 40.0, **settings, checkpoint=ckpt,
                     callback=interrupt_at(stage, iteration))
        resumed, resumed_history = identify(u + 5.0, y + 40.0, resume=ckpt, progress=False)
        assert_same_state(model, resumed)
        assert trace(resumed_history) == trace(history)
        assert resumed_history.guard == history.guard
        # the antecedent "auto" chose comes back from the checkpoint
        assert resumed.antecedent == model.antecedent
        assert resumed_history.antecedents == history.antecedents
    assert len(history.antecedents) > 1


def test_resume_with_input_features_is_bit_identical(data, tmp_path):
    """The basis and its fitted range come back from the checkpoint (issue 11)."""
    u, y = data
    settings = {"max_order": 2, "max_delay": 1, "rules": 2, "max_iter": 3, "sim_max_iter": 2,
                "rel_tol": 0.0, "patience": 100, "progress": False, "input_features": "poly",
                "feature_degree": 2}
    model, history = identify(u, y, **settings)
    assert model.features is not None
    ckpt = tmp_path / "ckpt.pt"
    with pytest.raises(Interrupt):
        identify(u, y, **settings, checkpoint=ckpt, callback=interrupt_at("simulation", 1))
    resumed, resumed_history = identify(u, y, resume=ckpt, progress=False)
    assert resumed.features is not None and resumed.features.degree == 2
    assert_same_state(model, resumed)
    assert trace(resumed_history) == trace(history)


def test_resume_with_output_products_is_bit_identical(data, tmp_path):
    """The products come back from the checkpoint with the model's settings."""
    u, y = data
    settings = {"na": 2, "nb": 2, "nk": 1, "rules": 2, "max_iter": 3, "sim_max_iter": 2,
                "rel_tol": 0.0, "patience": 100, "progress": False, "input_features": "none",
                "output_products": True}
    model, history = identify(u, y, **settings)
    assert model.output_products
    ckpt = tmp_path / "ckpt.pt"
    with pytest.raises(Interrupt):
        identify(u, y, **settings, checkpoint=ckpt, callback=interrupt_at("simulation", 1))
    resumed, resumed_history = identify(u, y, resume=ckpt, progress=False)
    assert resumed.output_products
    assert_same_state(model, resumed)
    assert trace(resumed_history) == trace(history)


def test_resume_keeps_the_partition_sets_auto_chose(tmp_path):
    """feature_sets="auto" chose the count in the structure search, which a resumed fit does
    not rerun: it must come back from the checkpoint, not from the settings' first count."""
    u, y, _ = fractional_hammerstein(500, alpha=0.8, nonlinearity="saturation",
                                     excitation="filtered_noise", noise=0.01, seed=1)
    settings = {"na": 2, "nb": 2, "nk": 1, "rules": 1, "max_iter": 3, "sim_max_iter": 2,
                "rel_tol": 0.0, "patience": 100, "progress": False,
                "input_features": "partition"}
    model, history = identify(u, y, **settings)
    assert model.features.sets > 3  # the premise: auto kept more than the first count
    ckpt = tmp_path / "ckpt.pt"
    with pytest.raises(Interrupt):
        identify(u, y, **settings, checkpoint=ckpt, callback=interrupt_at("simulation", 1))
    resumed, resumed_history = identify(u, y, resume=ckpt, progress=False)
    assert resumed.features.sets == model.features.sets
    assert_same_state(model, resumed)
    assert trace(resumed_history) == trace(history)
