"""Benchmark FractionalTSModel.simulate against three baselines, in the same run.

- ``simulate``: the recursion kernel (torchfuzzy/_recursion.py), whose backward and forward-mode
  rules are the adjoint and tangent recursions;
- ``e9fb0a3``: the kernel as it was at commit e9fb0a3: its step loops in torch ops on the CPU too
  (``_recursion_steps.NUMPY_ON_CPU = False``, what other devices run) and blocks of √N steps;
- ``loop``: the same blockwise long-memory loop with autograd recording every step (what
  ``simulate`` ran before the kernel, and still runs under torch.export/torch.compile);
- ``naive``: one step at a time, recomputing the full O(k) Grünwald–Letnikov sum
  Σ_i w_i ŷ(k-i) of the output history at every step.

All start at rest (no warm-up) on the same model and input; their outputs are compared. A last row
times a batch of windows (``--windows`` × ``--window-steps``, each warmed up by a measured past of
the same length, as the simulation stage's ``sim_window`` batches are) forward + backward.

    python scripts/bench_simulate.py                  # T = 1e3, 1e4, 1e5
    python scripts/bench_simulate.py --lengths 1000 --repeats 3
    python scripts/bench_simulate.py --threads 1 --cpu-time    # on a shared machine

Writes runs/bench_simulate/results.txt (the printed table).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
from datetime import datetime, timezone
from functools import partial
from pathlib import Path

import torch

from torchfuzzy import _recursion_steps
from torchfuzzy import simulate as sim
from torchfuzzy.model import FractionalTSModel


def make_model(n_rules: int, na: int, nb: int, seed: int) -> FractionalTSModel:
    """A stable random TS model: small consequents, rules spread over the antecedent space."""
    g = torch.Generator().manual_seed(seed)
    model = FractionalTSModel(1, na, nb, alpha=0.6)
    model.set_rules(torch.randn(n_rules, na + nb, generator=g, dtype=torch.float64),
                    torch.rand(n_rules, generator=g, dtype=torch.float64) + 1.0)
    with torch.no_grad():
        model.consequent.theta.copy_(
            0.15 * torch.randn(n_rules, na + nb, generator=g, dtype=torch.float64))
    u = torch.randn(1, 2000, 1, generator=g, dtype=torch.float64)
    y = torch.randn(1, 2000, 1, generator=g, dtype=torch.float64)
    model.fit_standardization(u, y)
    return model


def naive_simulate(model: FractionalTSModel, u: torch.Tensor) -> torch.Tensor:
    """Plain per-step free run from rest; the output's GL sum is recomputed in full each step."""
    B, T, _ = u.shape
    na, k0 = model.na, model.max_lag
    w = model.gl.weights(T).to(u.dtype)
    # The input part is known in advance; a naive loop would also precompute it.
    phi_u, _ = model.regressors(torch.cat([u.new_zeros(B, k0, 1), u], 1),
                                u.new_zeros(B, T + k0, 1))
    phi_u = phi_u[..., na:]
    history = u.new_zeros(B, 0)
    dys: list[torch.Tensor] = []
    for k in range(T):
        lags = [dys[k - i] if k - i >= 0 else u.new_zeros(B) for i in range(1, na + 1)]
        phi = torch.cat([torch.stack(lags, -1), phi_u[:, k]], -1)[:, None]
        mu = model.scheduler(model._standardise(phi))
        y_k = model.consequent(phi, mu)[:, 0, 0]
        history = torch.cat([history, y_k[:, None]], 1)
        # Δ^α ŷ(k) = Σ_{i=0..k} w_i ŷ(k-i): the full O(k) sum, every step.
        dys.append((history.flip(1) * w[: k + 1]).sum(1))
    return history[..., None]


def loop_simulate(
    model: FractionalTSModel, u: torch.Tensor, y_init: torch.Tensor, u_init: torch.Tensor
) -> torch.Tensor:
    """The free run with autograd recording every step of the blockwise loop."""
    sim._RECURSION = False
    try:
        return model.simulate(u, y_init, u_init)
    finally:
        sim._RECURSION = True


def e9fb0a3_simulate(
    model: FractionalTSModel, u: torch.Tensor, y_init: torch.Tensor, u_init: torch.Tensor
) -> torch.Tensor:
    """The free run as the kernel at e9fb0a3 ran it: torch step loops, blocks of max(32, √N)."""
    _recursion_steps.NUMPY_ON_CPU = False
    try:
        block = max(32, math.isqrt(y_init.shape[1] + u.shape[1]))
        return model.simulate(u, y_init, u_init, block_size=block)
    finally:
        _recursion_steps.NUMPY_ON_CPU = True


def at_rest(model: FractionalTSModel, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    k0 = model.max_lag
    return u.new_zeros(u.shape[0], k0, 1), u.new_zeros(u.shape[0], k0, u.shape[-1])


def run_mode(fn, mode: str, model: FractionalTSModel):
    """``fn`` without grad, or forward + backward of sum(ŷ²)."""
    if mode == "no-grad":
        with torch.no_grad():
            return fn()
    model.zero_grad(set_to_none=True)
    out = fn()
    out.square().sum().backward()
    return out.detach()


def timed(fn, repeats: int, clock=time.perf_counter) -> tuple[float, torch.Tensor]:
    """Median time of ``fn`` by ``clock``: the wall clock, or ``time.process_time`` (this
    process's CPU time, which other processes on a shared machine do not stretch)."""
    times, out = [], None
    for _ in range(repeats):
        t0 = clock()
        out = fn()
        times.append(clock() - t0)
    return statistics.median(times), out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--lengths", type=int, nargs="+", default=[1000, 10000, 100000])
    p.add_argument("--repeats", type=int, default=5, help="repeats of the blockwise simulation")
    p.add_argument("--naive-repeats", type=int, default=3)
    p.add_argument("--naive-max", type=int, default=10000,
                   help="longest horizon for the naive baseline (it is O(T²) in time and, with "
                        "grad, in memory)")
    p.add_argument("--loop-max", type=int, default=100000,
                   help="longest horizon for the autograd-recorded loop")
    p.add_argument("--windows", type=int, default=256, help="windows in the batched row")
    p.add_argument("--window-steps", type=int, default=256, help="steps of each window")
    p.add_argument("--rules", type=int, default=6)
    p.add_argument("--na", type=int, default=3)
    p.add_argument("--nb", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads (default: torch's); 1 on a shared machine, where two "
                        "threads contend with other processes for the cores")
    p.add_argument("--cpu-time", action="store_true",
                   help="time by this process's CPU time instead of the wall clock (with "
                        "--threads 1, on a shared machine)")
    p.add_argument("--out", type=Path, default=Path("runs/bench_simulate"))
    args = p.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    time_it = partial(timed, clock=time.process_time if args.cpu_time else time.perf_counter)

    model = make_model(args.rules, args.na, args.nb, args.seed)
    header = (
        f"{'T':>7} {'mode':>8} {'simulate s':>11} {'e9fb0a3 s':>10} {'loop s':>9} {'naive s':>9} "
        f"{'e9fb/sim':>9} {'loop/sim':>9} {'naive/sim':>10} {'max|Δ| e9fb':>12} "
        f"{'max|Δ| loop':>12} {'max|Δ| naive':>13}"
    )
    lines = [
        f"simulate benchmark, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC",
        f"machine: {platform.machine()}, {torch.get_num_threads()} torch threads, "
        f"torch {torch.__version__}, Python {platform.python_version()}; load average "
        f"{os.getloadavg()[0]:.2f} at the start",
        f"clock: {'CPU time of this process' if args.cpu_time else 'wall clock'}",
        f"model: {args.rules} rules, na={args.na}, nb={args.nb}, float64, median of "
        f"{args.repeats} (simulate, e9fb0a3, loop) / {args.naive_repeats} (naive) runs; "
        "'grad' = forward + backward of sum(ŷ²)",
        "",
        header,
        "-" * len(header),
    ]
    print("\n".join(lines), flush=True)
    for T in args.lengths:
        u = torch.randn(1, T, 1, generator=torch.Generator().manual_seed(T), dtype=torch.float64)
        rest = at_rest(model, u)
        for mode in ("no-grad", "grad"):
            t_sim, y_sim = time_it(partial(run_mode, partial(model.simulate, u), mode, model),
                                 args.repeats)
            t_old, y_old = time_it(
                partial(run_mode, partial(e9fb0a3_simulate, model, u, *rest), mode, model),
                args.repeats,
            )
            cells = [f"{T:>7} {mode:>8} {t_sim:>11.4f} {t_old:>10.4f}"]
            old = (f"{t_old / t_sim:>9.2f}", f"{float((y_sim - y_old).abs().max()):>12.1e}")
            if T <= args.loop_max:
                t_loop, y_loop = time_it(
                    partial(run_mode, partial(loop_simulate, model, u, *rest), mode, model),
                    args.repeats,
                )
                loop = (f"{t_loop:>9.4f}", f"{t_loop / t_sim:>9.2f}",
                        f"{float((y_sim - y_loop).abs().max()):>12.1e}")
            else:
                loop = (f"{'-':>9}", f"{'-':>9}", f"{'-':>12}")
            if T <= args.naive_max:
                t_naive, y_naive = time_it(
                    partial(run_mode, partial(naive_simulate, model, u), mode, model),
                    args.naive_repeats,
                )
                naive = (f"{t_naive:>9.4f}", f"{t_naive / t_sim:>10.1f}",
                         f"{float((y_sim - y_naive).abs().max()):>13.1e}")
            else:
                naive = (f"{'-':>9}", f"{'-':>10}", f"{'-':>13}")
            row = " ".join([*cells, loop[0], naive[0], old[0], loop[1], naive[1], old[1],
                            loop[2], naive[2]])
            print(row, flush=True)
            lines.append(row)
    # A batch of windows, each with a measured past as long as itself (the simulation stage's
    # sim_window batches), forward + backward.
    W, steps = args.windows, args.window_steps
    g = torch.Generator().manual_seed(1)
    u = torch.randn(W, steps, 1, generator=g, dtype=torch.float64)
    y_init = 0.1 * torch.randn(W, steps, 1, generator=g, dtype=torch.float64)
    u_init = torch.randn(W, steps, 1, generator=g, dtype=torch.float64)
    rows = {}
    for name, fn in (("simulate", model.simulate), ("e9fb0a3", partial(e9fb0a3_simulate, model)),
                     ("loop", partial(loop_simulate, model))):
        rows[name] = time_it(
            partial(run_mode, partial(fn, u, y_init, u_init), "grad", model), args.repeats
        )
    t_sim, y_sim = rows["simulate"]
    row = f"{W} windows × {steps} steps (warm-up {steps}), grad: simulate {t_sim:.4f} s" + "".join(
        f", {name} {t:.4f} s ({name}/sim {t / t_sim:.2f}, max|Δ| "
        f"{float((y_sim - y).abs().max()):.1e})"
        for name, (t, y) in rows.items() if name != "simulate"
    )
    print("\n" + row, flush=True)
    lines += ["", row, f"load average {os.getloadavg()[0]:.2f} at the end"]
    print(lines[-1])
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.txt").write_text("\n".join(lines) + "\n")
    print(f"\nwritten to {args.out / 'results.txt'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
