"""Benchmark FractionalTSModel.simulate (blockwise long-memory free run) against a naive loop.

The naive baseline is the obvious implementation: one step at a time, recomputing the full
O(k) Grünwald–Letnikov sum Σ_i w_i ŷ(k-i) of the output history at every step. Both start at rest
(no warm-up) on the same model and input, and their outputs are compared.

    python scripts/bench_simulate.py                  # T = 1e3, 1e4, 1e5
    python scripts/bench_simulate.py --lengths 1000 --repeats 3

Writes runs/bench_simulate/results.txt (the printed table).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import torch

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


def timed(fn, repeats: int) -> tuple[float, torch.Tensor]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--lengths", type=int, nargs="+", default=[1000, 10000, 100000])
    p.add_argument("--repeats", type=int, default=5, help="repeats of the blockwise simulation")
    p.add_argument("--naive-repeats", type=int, default=3)
    p.add_argument("--naive-max", type=int, default=10000,
                   help="longest horizon for the naive baseline (it is O(T²) in time and, with "
                        "grad, in memory)")
    p.add_argument("--rules", type=int, default=6)
    p.add_argument("--na", type=int, default=3)
    p.add_argument("--nb", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/bench_simulate"))
    args = p.parse_args(argv)

    model = make_model(args.rules, args.na, args.nb, args.seed)
    header = (f"{'T':>7} {'mode':>8} {'blockwise s':>12} {'naive s':>10} {'naive/block':>12} "
              f"{'max |Δŷ|':>10}")
    lines = [
        f"simulate benchmark, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC",
        f"machine: {platform.machine()}, {torch.get_num_threads()} torch threads, "
        f"torch {torch.__version__}, Python {platform.python_version()}",
        f"model: {args.rules} rules, na={args.na}, nb={args.nb}, one experiment, float64, "
        f"median of {args.repeats} (blockwise) / {args.naive_repeats} (naive) runs; "
        "'grad' = forward + backward of sum(ŷ²)",
        "",
        header,
        "-" * len(header),
    ]
    print("\n".join(lines), flush=True)
    for T in args.lengths:
        u = torch.randn(1, T, 1, generator=torch.Generator().manual_seed(T), dtype=torch.float64)
        for mode in ("no-grad", "grad"):
            def fast(mode=mode, u=u):
                if mode == "no-grad":
                    with torch.no_grad():
                        return model.simulate(u)
                model.zero_grad(set_to_none=True)
                out = model.simulate(u)
                out.square().sum().backward()
                return out.detach()

            def slow(mode=mode, u=u):
                if mode == "no-grad":
                    with torch.no_grad():
                        return naive_simulate(model, u)
                model.zero_grad(set_to_none=True)
                out = naive_simulate(model, u)
                out.square().sum().backward()
                return out.detach()

            t_fast, y_fast = timed(fast, args.repeats)
            if T <= args.naive_max:
                t_slow, y_slow = timed(slow, args.naive_repeats)
                diff = float((y_fast - y_slow).abs().max())
                row = (f"{T:>7} {mode:>8} {t_fast:>12.4f} {t_slow:>10.4f} "
                       f"{t_slow / t_fast:>12.1f} {diff:>10.1e}")
            else:
                row = f"{T:>7} {mode:>8} {t_fast:>12.4f} {'-':>10} {'-':>12} {'-':>10}"
            print(row, flush=True)
            lines.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.txt").write_text("\n".join(lines) + "\n")
    print(f"\nwritten to {args.out / 'results.txt'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
