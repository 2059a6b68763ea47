"""The recursion kernel of the free run: the same run, gradients and Jacobians as autograd's record
of the step-by-step loop, checked against that loop and by gradcheck (float64), with the step
loops of a single experiment on numpy (the CPU's path) and on torch (every other device's)."""

from __future__ import annotations

import warnings

import pytest
import torch

from torchfuzzy import _recursion, _recursion_steps
from torchfuzzy import simulate as sim
from torchfuzzy.model import FractionalTSModel

D = torch.float64


@pytest.fixture(params=["numpy", "torch"])
def steps(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Which step loops a single experiment on the CPU runs; more experiments run torch's."""
    monkeypatch.setattr(_recursion_steps, "NUMPY_ON_CPU", request.param == "numpy")
    return request.param


def _gl(alpha: float, n: int) -> torch.Tensor:
    w = [1.0]
    for j in range(1, n):
        w.append(w[-1] * (1.0 - (alpha + 1.0) / j))
    return torch.tensor(w, dtype=D)


def _problem(
    B: int, T0: int, H: int, na: int, n: int, seed: int = 0, slots: int = 1
) -> tuple[torch.Tensor, ...]:
    """A run's arguments; S ``(na, P + 1, 2n)`` in window order as the model builds it: the
    squares (slot 0) in the memberships, the products (slots 1 … P - 1, only with the older lags
    inside the window) and the lags (the last slot) in the local models."""
    g = torch.Generator().manual_seed(seed)
    S = 0.3 * torch.randn(na, slots + 1, 2 * n, generator=g, dtype=D)
    S[:, 0, :n] = -0.2 * S[:, 0, :n].abs()  # memberships that fall off far from the centres
    S[:, 1:slots, :n] = 0.0  # products only in the local models
    if slots == 1:
        S[:, 0, n:] = 0.0  # local models linear in the lags, as the model's without products
    else:
        S[:, :slots, n:] *= 0.2 / na
    for q in range(na):  # entry (q, m) is d(q) d(q - m): none reaching before the window
        S[q, q + 1 : slots] = 0.0
    S[:, -1, n:] *= 0.5 / na  # and stable
    offset = 0.5 * torch.randn(B, H, 2 * n, generator=g, dtype=D)
    y_init = torch.randn(B, T0, generator=g, dtype=D)
    return offset, S, y_init, _gl(0.6, T0 + H)


def _loop(offset, S, y_init, w, n, block):
    """The autograd-recorded blockwise loop, whole history like the kernel's."""
    y = sim._block_loop(
        offset,
        S,
        y_init[..., None],
        w,
        n_rules=n,
        na=S.shape[0],
        block_size=block,
        bound=None,
    )
    return torch.cat([y_init, y[..., 0]], dim=1)


def _kernel(offset, S, y_init, w, n, block):
    """The recursion on S ``(…, na, P + 1, 2n)``, flattened to its rows as it takes them."""
    slots = S.shape[-2] - 1
    flat = S.reshape(*S.shape[:-3], S.shape[-3] * S.shape[-2], S.shape[-1])
    return _recursion.recursion(offset, flat, y_init, w, n, block, slots=slots)


@pytest.mark.parametrize("products", [False, True])
@pytest.mark.parametrize(
    ("B", "T0", "H", "na", "block"),
    [
        (1, 3, 200, 3, 32),
        (1, 1, 90, 1, 7),
        (3, 7, 97, 2, 8),
        (2, 1, 50, 1, 64),
        (2, 40, 130, 4, 16),
    ],
)
def test_the_run_is_the_loops_run(
    B: int, T0: int, H: int, na: int, block: int, products: bool, steps: str
) -> None:
    offset, S, y_init, w = _problem(B, T0, H, na, 4, slots=na if products else 1)
    torch.testing.assert_close(
        _kernel(offset, S, y_init, w, 4, block),
        _loop(offset, S, y_init, w, 4, block),
        rtol=0,
        atol=1e-12,
    )


@pytest.mark.parametrize(
    ("B", "numpy_steps", "slots"), [(1, True, 1), (1, False, 1), (2, True, 1), (1, True, 3),
                                    (2, True, 3), (1, False, 2)]
)
def test_reverse_and_forward_mode_pass_gradcheck(
    B: int, numpy_steps: bool, slots: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every entry of S gets its derivative, those of the products too (the gains of a product
    go to both of its lags)."""
    monkeypatch.setattr(_recursion_steps, "NUMPY_ON_CPU", numpy_steps)
    offset, S, y_init, w = _problem(B, 4, 30, 3, 3, slots=slots)
    S = S.reshape(-1, S.shape[-1])
    offset, S, y_init, w = (t.requires_grad_() for t in (offset, S, y_init, w))

    def f(o, s, yi, ww):
        return _recursion.recursion(o, s, yi, ww, 3, 8, slots=slots)

    assert torch.autograd.gradcheck(f, (offset, S, y_init, w))
    assert torch.autograd.gradcheck(
        f,
        (offset, S, y_init, w),
        check_forward_ad=True,
        check_backward_ad=False,
        check_batched_grad=False,
    )


@pytest.mark.parametrize("per_experiment", [False, True])
def test_one_experiments_gradients_match_the_loop(per_experiment: bool, steps: str) -> None:
    """One experiment's forward and adjoint steps (numpy on the CPU): the values and all four
    gradients of the loop's, with S and w shared or given per experiment (the vmap fold)."""
    offset, S, y_init, w = _problem(1, 6, 150, 3, 4, seed=4)
    g = torch.randn(1, 156, generator=torch.Generator().manual_seed(5), dtype=D)

    def run(fn, S_arg, w_arg):
        args = [t.clone().requires_grad_() for t in (offset, S_arg, y_init, w_arg)]
        y = fn(*args, 4, 16)
        return y.detach(), torch.autograd.grad((y * g).sum(), args)

    want_y, want = run(_loop, S, w)
    if per_experiment:
        got_y, got = run(_kernel, S[None], w[None])
        got = tuple(t.reshape(r.shape) for t, r in zip(got, want))
    else:
        got_y, got = run(_kernel, S, w)
    torch.testing.assert_close(got_y, want_y, rtol=0, atol=1e-12)
    for a, b in zip(got, want):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def test_one_experiment_on_the_cpu_runs_no_torch_step(monkeypatch: pytest.MonkeyPatch) -> None:
    """The speed-up's premise: a single experiment's forward and adjoint steps on the CPU issue
    no torch op per step (the tangent's always do, and so do several experiments')."""

    def refused(*args):
        raise AssertionError("the torch step loop ran")

    monkeypatch.setattr(_recursion_steps, "_forward_torch", refused)
    monkeypatch.setattr(_recursion_steps, "_adjoint_torch", refused)
    for dtype in (torch.float32, D):
        offset, S, y_init, w = (t.to(dtype) for t in _problem(1, 3, 60, 2, 3))
        S.requires_grad_()
        _kernel(offset, S, y_init, w, 3, 16).square().sum().backward()
        assert S.grad is not None and torch.isfinite(S.grad).all()
    with pytest.raises(AssertionError, match="torch step loop"):
        _kernel(*_problem(2, 3, 60, 2, 3), 3, 16)


def test_float32_one_experiment_matches_the_torch_steps(monkeypatch: pytest.MonkeyPatch) -> None:
    """In float32 the numpy path (Python floats inside a step) agrees with torch's float32 ops
    to float32 rounding."""
    offset, S, y_init, w = (t.float() for t in _problem(1, 3, 300, 3, 4, seed=6))
    numpy_run = _kernel(offset, S, y_init, w, 4, 32)
    monkeypatch.setattr(_recursion_steps, "NUMPY_ON_CPU", False)
    torch.testing.assert_close(numpy_run, _kernel(offset, S, y_init, w, 4, 32))


def test_a_diverging_run_overflows_as_with_torch_ops(monkeypatch: pytest.MonkeyPatch) -> None:
    """Overflow inside a numpy step gives the inf and nan torch's ops give, silently, so that
    the divergence test after the block reports it."""
    offset, S, y_init, w = _problem(1, 3, 400, 2, 2)
    S[:, -1, 2:] = 3.0  # local models that amplify the lags: the run explodes
    runs = []
    for numpy_steps in (True, False):
        monkeypatch.setattr(_recursion_steps, "NUMPY_ON_CPU", numpy_steps)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            runs.append(_kernel(offset, S, y_init, w, 2, 16))
    got, want = runs
    finite = torch.isfinite(want)
    assert not finite.all() and finite[0, :50].all()
    torch.testing.assert_close(torch.isfinite(got), finite, rtol=0, atol=0)
    torch.testing.assert_close(got[finite], want[finite], rtol=1e-12, atol=0)


def _scaled(fn, offset, S, y_init, w):
    """A map from four scalars to the run, so that its Jacobian touches every input."""
    return lambda p: fn(offset * p[0], S * p[1], y_init * p[2], w * p[3], 3, 16)


@pytest.mark.parametrize(("B", "slots"), [(1, 1), (2, 1), (1, 3), (2, 3)])
def test_jacfwd_and_the_backward_match_the_loop(B: int, slots: int) -> None:
    offset, S, y_init, w = _problem(B, 5, 120, 3, 3, seed=1, slots=slots)
    p = torch.tensor([1.0, 1.1, 0.9, 1.05], dtype=D)
    kernel, loop = _scaled(_kernel, offset, S, y_init, w), _scaled(_loop, offset, S, y_init, w)
    expected = torch.func.jacfwd(loop)(p)
    torch.testing.assert_close(torch.func.jacfwd(kernel)(p), expected, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(torch.func.jacrev(kernel)(p), expected, rtol=1e-10, atol=1e-12)
    # torch.func.grad runs the adjoint unbatched (for one experiment, its numpy steps).
    torch.testing.assert_close(
        torch.func.grad(lambda q: kernel(q).square().sum())(p),
        torch.func.grad(lambda q: loop(q).square().sum())(p),
        rtol=1e-10,
        atol=1e-12,
    )


def test_vmap_over_the_model_is_one_run_per_model() -> None:
    offset, S, y_init, w = _problem(2, 5, 60, 2, 3, seed=2)
    ps = torch.tensor([[1.0, 1.0, 1.0, 1.0], [0.9, 1.2, 1.1, 0.95], [1.1, 0.8, 1.0, 1.02]], dtype=D)
    kernel, loop = _scaled(_kernel, offset, S, y_init, w), _scaled(_loop, offset, S, y_init, w)
    batched = torch.func.vmap(kernel)(ps)
    for i, p in enumerate(ps):
        torch.testing.assert_close(batched[i], loop(p), rtol=0, atol=1e-12)


def _fitted_model() -> tuple[FractionalTSModel, torch.Tensor]:
    g = torch.Generator().manual_seed(3)
    model = FractionalTSModel(1, 2, 2, alpha=0.6)
    model.set_rules(
        torch.randn(4, 4, generator=g, dtype=D), torch.rand(4, generator=g, dtype=D) + 1
    )
    with torch.no_grad():
        model.consequent.theta.copy_(0.2 * torch.randn(4, 4, generator=g, dtype=D))
    u = torch.randn(2, 300, 1, generator=g, dtype=D)
    model.fit_standardization(u, 0.3 * torch.randn(2, 300, 1, generator=g, dtype=D))
    return model, u


@pytest.mark.parametrize("experiments", [1, 2])
def test_simulate_gradients_match_the_recorded_loop(monkeypatch, experiments: int) -> None:
    """model.simulate's gradients with respect to α, the widths, θ and u are the loop's."""
    model, u = _fitted_model()
    u = u[:experiments].clone().requires_grad_()
    scheduler, consequent = model._require_rules()

    def grads():
        model.zero_grad(set_to_none=True)
        u.grad = None
        model.simulate(u).square().sum().backward()
        return [model.gl.raw_alpha.grad, scheduler.raw_widths.grad, consequent.theta.grad, u.grad]

    kernel = grads()
    monkeypatch.setattr(sim, "_RECURSION", False)  # the autograd-recorded loop
    for got, want in zip(kernel, grads()):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)


def test_a_single_rule_width_has_exactly_zero_derivative() -> None:
    """One rule's membership normalises to exactly 1, so its width cannot move the run: LM's
    Marquardt scaling turns rounding noise in that column into a huge step."""
    model, u = _fitted_model()
    model.set_rules(model.scheduler.centers[:1].clone(), model.scheduler.widths[:1].clone())
    with torch.no_grad():
        model.consequent.theta.copy_(0.2 * torch.ones(1, 4, dtype=D))
    scheduler = model.scheduler
    model.zero_grad(set_to_none=True)
    model.simulate(u).square().sum().backward()
    assert torch.count_nonzero(scheduler.raw_widths.grad) == 0

    class Sim(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.model = model

        def forward(self) -> torch.Tensor:
            return self.model.simulate(u)

    sim_module = Sim()

    def f(r: torch.Tensor) -> torch.Tensor:
        return torch.func.functional_call(sim_module, {"model.scheduler.raw_widths": r}, ())

    J = torch.func.jacfwd(f)(scheduler.raw_widths.detach().clone())
    assert torch.count_nonzero(J) == 0


def test_a_second_derivative_is_refused_not_wrong() -> None:
    offset, S, y_init, w = _problem(1, 3, 20, 2, 2)
    w = w.clone().requires_grad_()
    (g,) = torch.autograd.grad(
        _kernel(offset, S, y_init, w, 2, 8).square().sum(), w, create_graph=True
    )
    with pytest.raises((NotImplementedError, RuntimeError)):
        torch.autograd.grad(g.sum(), w)
