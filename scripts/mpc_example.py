"""The fitted model inside a larger torch program: open-loop MPC-style input design.

Fits the paper's academic system (section 4.1; generated data, nothing to download), freezes the
model (``requires_grad_(False)``), then optimises an input sequence u with Adam so that the
model's free run ``model.simulate(u)`` tracks a reference, with penalties on u's size and rate:

    J(u) = mean((ŷ(u) - r)²) + λ_u mean(u²) + λ_Δu mean((u(k) - u(k-1))²)

Gradients flow from ŷ back to u through the fractional recursion (the long-memory GL sums
included). The reference is a smoothed step followed by a sine; the academic system's fractional
differences of a constant decay to zero, so holding a step needs a growing input, which the
penalties trade off against the error. Writes ``OUT/tracking.png`` and ``OUT/result.json`` and
prints the RMS tracking error before (u = 0) and after.

    python scripts/mpc_example.py            # 10-30 s on 2 shared CPU cores
    python scripts/mpc_example.py --quick    # smoke test
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import torch
from torch import Tensor

from torchfuzzy import FractionalTSModel, academic_example, identify, save_figure
from torchfuzzy.experiment import write_json_atomic


def fit_plant(*, quick: bool, seed: int, device: str) -> FractionalTSModel:
    """Fit the fuzzy model of the academic system on 500 generated samples."""
    u, y, _ = academic_example(500, seed=seed)
    iters = {"max_iter": 2, "sim_max_iter": 1} if quick else {"max_iter": 15, "sim_max_iter": 5}
    model, _ = identify(u, y, na=3, nb=3, rules=3, alpha0=0.5, focus="simulation",
                        device=device, progress=False, **iters)
    return model


def reference(horizon: int, *, device: str) -> Tensor:
    """A smoothed step (0 → 0.5) for the first half, then a sine around it; ``(1, T, 1)``."""
    k = torch.arange(horizon, dtype=torch.float64, device=device)
    half = horizon // 2
    step = 0.5 * (1.0 - torch.exp(-k / 8.0))
    sine = 0.5 + 0.4 * torch.sin(2 * math.pi * (k - half) / 40.0)
    return torch.where(k < half, step, sine)[None, :, None]


def tracking_rmse(model: FractionalTSModel, u: Tensor, r: Tensor) -> float:
    with torch.no_grad():
        return float((model.simulate(u) - r).square().mean().sqrt())


def design_input(
    model: FractionalTSModel,
    r: Tensor,
    *,
    iters: int,
    lr: float = 0.05,
    weight_u: float = 1e-3,
    weight_du: float = 1e-2,
) -> tuple[Tensor, list[float], float]:
    """Adam on the input sequence; returns ``(u, cost per iteration, max |∂J/∂u| at start)``."""
    u = torch.zeros_like(r, requires_grad=True)
    opt = torch.optim.Adam([u], lr=lr)
    costs: list[float] = []
    first_grad = math.nan
    for i in range(iters):
        opt.zero_grad()
        y_hat = model.simulate(u)
        du = u[:, 1:] - u[:, :-1]
        cost = ((y_hat - r).square().mean() + weight_u * u.square().mean()
                + weight_du * du.square().mean())
        cost.backward()
        if i == 0:
            first_grad = float(u.grad.abs().max())
            if not math.isfinite(first_grad):
                raise FloatingPointError("the gradient of the tracking cost is not finite")
        opt.step()
        costs.append(float(cost.detach()))
    return u.detach(), costs, first_grad


def plot(r: Tensor, y0: Tensor, y: Tensor, u: Tensor, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 5.5), layout="constrained")
    ax_y, ax_u = fig.subplots(2, 1, sharex=True)
    k = torch.arange(r.shape[1]).numpy()
    ax_y.plot(k, r[0, :, 0].cpu().numpy(), "k--", label="reference")
    ax_y.plot(k, y0[0, :, 0].cpu().numpy(), color="0.6", label="u = 0 (before)")
    ax_y.plot(k, y[0, :, 0].cpu().numpy(), label="achieved (model free run)")
    ax_y.set_ylabel("y")
    ax_y.legend(loc="upper left")
    ax_y.set_title("Tracking with the frozen fractional TS model")
    ax_u.step(k, u[0, :, 0].cpu().numpy(), where="post")
    ax_u.set_ylabel("designed u")
    ax_u.set_xlabel("k")
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/mpc_example"),
                        help="output directory (default: runs/mpc_example)")
    parser.add_argument("--horizon", type=int, default=120, help="samples to track")
    parser.add_argument("--iters", type=int, default=150, help="Adam iterations on u")
    parser.add_argument("--seed", type=int, default=1, help="seed of the data generator")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu",
                        help="where to run (default: cuda when available)")
    parser.add_argument("--quick", action="store_true",
                        help="tiny fit, 40 samples, 15 iterations (smoke test)")
    args = parser.parse_args(argv)
    horizon, iters = (40, 15) if args.quick else (args.horizon, args.iters)

    started = time.perf_counter()
    model = fit_plant(quick=args.quick, seed=args.seed, device=args.device)
    fit_seconds = time.perf_counter() - started
    model.requires_grad_(False)  # the plant model is fixed; only u is optimised

    r = reference(horizon, device=args.device)
    u0 = torch.zeros_like(r)
    before = tracking_rmse(model, u0, r)
    started = time.perf_counter()
    u, costs, grad0 = design_input(model, r, iters=iters)
    design_seconds = time.perf_counter() - started
    after = tracking_rmse(model, u, r)

    with torch.no_grad():
        plot(r, model.simulate(u0), model.simulate(u), u, args.out / "tracking.png")
    result = {
        "rmse_before": before, "rmse_after": after, "cost_first": costs[0],
        "cost_last": costs[-1], "max_abs_grad_first": grad0, "horizon": horizon,
        "iters": iters, "fit_seconds": fit_seconds, "design_seconds": design_seconds,
        "alpha": model.alpha.item(), "n_rules": model.n_rules, "device": args.device,
    }
    write_json_atomic(args.out / "result.json", result)
    print(f"fitted α̂ = {result['alpha']:.3f}, {model.n_rules} rules in {fit_seconds:.1f} s")
    print(f"RMS tracking error: {before:.4f} before (u = 0), {after:.4f} after {iters} Adam "
          f"iterations ({design_seconds:.1f} s); figure in {args.out / 'tracking.png'}")
    return result


if __name__ == "__main__":
    main()
