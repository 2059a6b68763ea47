"""Test models shared by test_model.py and test_simulate.py (as torchdiffeq's tests/problems.py):
fuzzy models whose rules all hold one fractional ARX, so the model is that ARX exactly."""

from __future__ import annotations

import torch

from torchfuzzy.model import FractionalTSModel

F64 = torch.float64


def arx_model(n_rules: int, a, b, *, n_inputs=1, nk=1, alpha=0.6, seed=0, bias=False,
              memory=None) -> FractionalTSModel:
    """y(k) = -Σ a_i Δy(k-i) + Σ_j Σ_l b_jl Δu_j(k-nk_j-l) in every rule (random centres and
    widths, which then do not matter); ``b`` is one list per input."""
    g = torch.Generator().manual_seed(seed)
    nb = [len(bj) for bj in b]
    model = FractionalTSModel(n_inputs, len(a), nb, nk, alpha=alpha, bias=bias, memory=memory)
    d = model.n_antecedents
    model.set_rules(torch.randn(n_rules, d, generator=g, dtype=F64),
                    torch.rand(n_rules, generator=g, dtype=F64) + 0.5)
    row = torch.tensor([-x for x in a] + [x for bj in b for x in bj], dtype=F64)
    if bias:
        row = torch.cat([row, torch.zeros(1, dtype=F64)])
    model.consequent.load_solution(row.expand(n_rules, -1).clone())
    return model


def signals(batch, time, n_inputs, seed=0, dtype=F64) -> tuple[torch.Tensor, torch.Tensor]:
    """White u ``(batch, time, n_inputs)`` and y ``(batch, time, 1)``."""
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(batch, time, n_inputs, generator=g, dtype=dtype)
    y = torch.randn(batch, time, 1, generator=g, dtype=dtype)
    return u, y
