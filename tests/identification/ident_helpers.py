"""What the identification tests share: small settings, data, and state/trace comparisons."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from torchfuzzy import academic_example, identify

# Small, fast settings shared by most fits: 200 training samples, φ of 4 columns, and the
# paper's pipeline (fixed structure and α0, one-step rule count, every φ column in the antecedent,
# no operating point, no guard), so that each test sees the stage it is about.
SMALL = {"na": 2, "nb": 2, "nk": 1, "alpha0": 0.5, "rule_score": "one_step", "offset": "none",
         "antecedent": None, "guard": False, "input_features": "none", "progress": False}


def small_data() -> tuple[torch.Tensor, torch.Tensor]:
    u, y, _ = academic_example(400, seed=1)
    return u[:200], y[:200]


def fractional_arx(n: int, alpha: float, a: tuple[float, float], b: tuple[float, float],
                   seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """y(k) = -a1 Δ^α y(k-1) - a2 Δ^α y(k-2) + b1 Δ^α u(k-1) + b2 Δ^α u(k-2), zero history,
    by a plain loop over k (independent of the library's GL code)."""
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(n, generator=g, dtype=torch.float64).tolist()
    w = [1.0]
    for j in range(1, n):
        w.append(w[-1] * (1.0 - (alpha + 1.0) / j))

    def gl(x: list[float], k: int) -> float:
        return sum(w[j] * x[k - j] for j in range(k + 1))

    du = [gl(u, k) for k in range(n)]
    y, dy = [0.0] * n, [0.0] * n
    for k in range(n):
        for i in (1, 2):
            if k >= i:
                y[k] += -a[i - 1] * dy[k - i] + b[i - 1] * du[k - i]
        dy[k] = gl(y, k)
    return torch.tensor(u, dtype=torch.float64), torch.tensor(y, dtype=torch.float64)


def assert_same_state(m1: nn.Module, m2: nn.Module) -> None:
    s1, s2 = m1.state_dict(), m2.state_dict()
    assert s1.keys() == s2.keys()
    for k in s1:
        assert torch.equal(s1[k], s2[k]), f"{k} differs: {s1[k]} vs {s2[k]}"


def trace(history) -> list[tuple]:
    return [(r["stage"], r["iteration"], r["cost"], r["holdout"], r["alpha"])
            for r in history.records]


class Interrupt(Exception):
    pass


def resumed_after_interrupt(u, y, settings: dict, stage: str, iteration: int, path):
    """``identify(u, y, **settings)`` interrupted at ``stage``'s ``iteration`` with its
    checkpoint in ``path``, then resumed from it: ``(model, history)``."""
    with pytest.raises(Interrupt):
        identify(u, y, **settings, checkpoint=path, callback=interrupt_at(stage, iteration))
    return identify(u, y, resume=path, progress=False)


def interrupt_at(stage: str, iteration: int):
    def callback(record: dict) -> None:
        if record["stage"] == stage and record["iteration"] == iteration:
            raise Interrupt

    return callback



# The reference fit: both stages, LM.
FULL = {**SMALL, "rules": 2, "max_iter": 6, "sim_max_iter": 4, "rel_tol": 0.0, "patience": 100}


def saturating_sensor(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """First-order mixing, then a saturating sensor: x(k) = 0.8 x(k-1) + 0.2 u(k-1),
    y = tanh(2.5 x) + white noise (std 0.01), u random levels held 20 samples."""
    g = torch.Generator().manual_seed(seed)
    levels = torch.rand(n // 20 + 1, generator=g, dtype=torch.float64) * 2 - 1
    u = levels.repeat_interleave(20)[:n]
    x = torch.zeros(n, dtype=torch.float64)
    for k in range(1, n):
        x[k] = 0.8 * x[k - 1] + 0.2 * u[k - 1]
    return u, torch.tanh(2.5 * x) + 0.01 * torch.randn(n, generator=g, dtype=torch.float64)
