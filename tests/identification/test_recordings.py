"""Several recordings of different lengths, each its own experiment (issue 12)."""

from __future__ import annotations

import pytest
import torch

from torchfuzzy import FractionalTSModel, academic_example, identify
from torchfuzzy.consequent import solve_consequents
from torchfuzzy.identification.objective import FreeRunResidual
from torchfuzzy.identification.recordings import stack_recordings
from torchfuzzy.identification.run import TrainingData
from torchfuzzy.simulate import free_run

from .ident_helpers import SMALL, assert_same_state, trace

# A short but complete pipeline: guard, operating point, rule search by free run, both stages.
QUICK = {**SMALL, "guard": True, "offset": "mean", "rules": "auto", "rule_score": "free_run",
         "max_iter": 2, "focus": "simulation", "sim_max_iter": 2}


@pytest.fixture(scope="module")
def recordings():
    u1, y1, _ = academic_example(260, seed=1)
    u2, y2, _ = academic_example(170, seed=2)
    return [(u1, y1), (u2[:, None], y2[:, None])]


def test_a_list_of_one_recording_is_the_tensor_call_bit_for_bit(recordings):
    u, y = recordings[0]
    m1, h1 = identify(u, y, **QUICK)
    m2, h2 = identify([(u, y)], **QUICK)
    assert_same_state(m1, m2)
    assert trace(h1) == trace(h2) and h1.guard == h2.guard


def test_recordings_of_one_length_are_the_batch_call_bit_for_bit():
    u1, y1, _ = academic_example(200, seed=1)
    u2, y2, _ = academic_example(200, seed=2)
    batch = identify(torch.stack([u1, u2])[..., None], torch.stack([y1, y2])[..., None], **QUICK)
    listed = identify([(u1, y1), (u2, y2)], **QUICK)
    assert_same_state(batch[0], listed[0])
    assert trace(batch[1]) == trace(listed[1])


def test_the_least_squares_of_padded_recordings_are_those_of_each_recording_alone(recordings):
    """θ of a one-rule fit solves the normal equations of every real row of both recordings,
    each built from its own zero history: the padding of the shorter one enters nothing."""
    model, _ = identify(recordings, **{**SMALL, "rules": 1, "max_iter": 0})
    phis, targets = [], []
    for u, y in recordings:
        phi, target = model.regressors(u, y)
        phis.append(phi.reshape(-1, phi.shape[-1]))
        targets.append(target.reshape(-1, 1))
    phi, target = torch.cat(phis), torch.cat(targets)
    theta = solve_consequents(phi, torch.ones_like(target), target, ridge=1e-8)
    torch.testing.assert_close(model.consequent.theta.detach(), theta, rtol=1e-9, atol=1e-12)
    # and the operating point is the mean of the real samples only
    ys = torch.cat([torch.as_tensor(y).reshape(-1) for _, y in recordings])
    fitted, _ = identify(recordings, **{**SMALL, "rules": 1, "max_iter": 0, "offset": "mean"})
    torch.testing.assert_close(fitted.y_offset.reshape(()), ys.mean(), rtol=1e-12, atol=0)


def test_each_recording_holds_out_the_tail_of_its_own_rows():
    u = torch.zeros(2, 300, 1, dtype=torch.float64)
    data = TrainingData(u, u, [223, 133], 3, lengths=(300, 180))
    assert data.fit.shape == data.held.shape == (2, 297)
    assert data.fit.sum(1).tolist() == [223, 133]
    assert data.held.sum(1).tolist() == [74, 44]
    assert not (data.fit & data.held).any()
    assert not data.real[1, 177:].any() and data.real[1, :177].all()  # padding: neither
    assert data.held[1, 133:177].all() and data.fit[1, :133].all()
    assert data.starts == (226, 136)


def test_identify_splits_each_recording_by_the_holdout(recordings):
    _, history = identify(recordings, **{**QUICK, "na": "auto", "max_order": 2})
    assert history.structure["holdout_start"] == [195, 128]  # 75 % of 260 and of 170


def test_the_held_out_free_run_pools_each_recording_run_after_its_own_past(recordings):
    u, y, lengths = stack_recordings(recordings)
    model, _ = identify(recordings, **{**SMALL, "rules": 2, "max_iter": 0})
    data = TrainingData(u, y, [180, 110], model.max_lag, lengths)

    def simulate(u_f, y_w, u_w):
        return free_run(model, u_f, y_init=y_w, u_init=u_w)

    errors = []
    for (u_r, y_r), t0 in zip(recordings, data.starts):
        u_r, y_r = model._check_io(u_r, y_r)
        errors.append((y_r[:, t0:] - simulate(u_r[:, t0:], y_r[:, :t0], u_r[:, :t0])).reshape(-1))
    expected = torch.cat(errors).square().mean()
    torch.testing.assert_close(data.held_out_free_run(simulate), expected, rtol=1e-10, atol=0)

    # the simulation stage's residual: each run stops at its recording's end, padding is 0
    k0 = model.max_lag
    steps = tuple(n - k0 for n in lengths)
    r = FreeRunResidual(model)(u[:, k0:], y[:, k0:], u[:, :k0], y[:, :k0], steps)
    for b, (u_r, y_r) in enumerate(recordings):
        u_r, y_r = model._check_io(u_r, y_r)
        alone = (y_r[:, k0:] - free_run(model, u_r[:, k0:], y_init=y_r[:, :k0],
                                        u_init=u_r[:, :k0]))[0, :, 0]
        torch.testing.assert_close(r[b, : steps[b]], alone, rtol=1e-10, atol=1e-12)
        assert (r[b, steps[b]:] == 0).all()


def test_windows_and_validation_recordings_run(recordings):
    seen = []

    class Logger:
        def scalars(self, step, values):
            seen.append(values["J/validation"])

    (u1, y1), second = recordings
    model, _ = identify(recordings, **{**QUICK, "sim_window": 40}, logger=Logger(),
                        validation=[second, (u1[:100], y1[:100])])
    assert isinstance(model, FractionalTSModel) and seen
    assert all(torch.isfinite(torch.tensor(seen)))


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda r: [r[0], (torch.stack([r[1][0][:, 0]] * 2, -1), r[1][1])],
         "recording 1 has 2 input column"),
        (lambda r: [r[0], (r[1][0].clone().index_fill_(0, torch.tensor([5]), float("nan")),
                           r[1][1])], "recording 1 u contains 1 non-finite"),
        (lambda r: [(r[0][0][:5], r[0][1][:5]), r[1]], "recording 0 has 5 samples"),
        (lambda r: [r[0], (r[1][0][None, :, :].expand(2, -1, -1), r[1][1][None].expand(2, -1, -1))],
         "recording 1 holds a batch of 2"),
        (lambda r: [r[0], r[1][0]], "recording 1 must be a (u, y) pair"),
    ],
)
def test_bad_recordings_are_named(recordings, make, message):
    with pytest.raises((ValueError, TypeError), match=message.replace("(", r"\(").replace(
            ")", r"\)")):
        identify(make(recordings), **SMALL, max_iter=0)


def test_a_recording_too_short_for_the_structure_search_is_named(recordings):
    u, y = recordings[1]
    with pytest.raises(ValueError, match="recording 1 has 6 samples"):
        identify([recordings[0], (u[:6], y[:6])], **{**SMALL, "na": "auto"}, max_iter=0)


def test_identify_without_y_needs_a_list():
    with pytest.raises(TypeError, match="needs y"):
        identify(torch.zeros(10))
