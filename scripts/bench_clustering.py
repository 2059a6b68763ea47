"""Benchmark torchfuzzy.clustering.fcm against scikit-fuzzy's cmeans (or a numpy FCM).

FCM with c = 6, m = 2, d = 6 on N uniform float64 points. Both implementations start from the
same point (the memberships of the same initial centres, eq 17) and are timed

- per iteration: a fixed number of iterations (tolerance 0, so both run them all);
- to convergence: our relative tolerance on H against skfuzzy's tolerance on ‖ΔU‖, and the
  final objectives are compared (printed as a check).

Medians over ``--repeats``. Peak memory is checked as the growth of the process's maximum
resident set size, against the size of one N×c and one N×N float64 matrix.

    python scripts/bench_clustering.py
    python scripts/bench_clustering.py --sizes 1000 10000 --repeats 3
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch

from torchfuzzy.clustering import fcm, fcm_membership

try:
    import skfuzzy

    BASELINE = f"skfuzzy.cmeans {skfuzzy.__version__}"
except ImportError:  # pragma: no cover - depends on the environment
    skfuzzy = None
    BASELINE = "numpy FCM (in this script)"


def numpy_fcm(data: np.ndarray, u0: np.ndarray, m: float, error: float, maxiter: int):
    """Plain vectorised numpy FCM with skfuzzy's conventions: data (d, N), u (c, N)."""
    u = u0
    jm = []
    for _ in range(maxiter):
        um = u**m
        cntr = um @ data.T / um.sum(1, keepdims=True)
        d2 = ((data.T[None, :, :] - cntr[:, None, :]) ** 2).sum(2)
        d2 = np.fmax(d2, np.finfo(np.float64).eps)
        jm.append(float((um * d2).sum()))
        inv = d2 ** (-1.0 / (m - 1.0))
        u_new = inv / inv.sum(0, keepdims=True)
        if np.linalg.norm(u_new - u) < error:
            u = u_new
            break
        u = u_new
    return cntr, u, np.array(jm)


def baseline(data: np.ndarray, u0: np.ndarray, m: float, error: float, maxiter: int):
    """(centres, final objective, iterations) of the baseline."""
    if skfuzzy is not None:
        cntr, _, _, _, jm, p, _ = skfuzzy.cmeans(data, u0.shape[0], m, error, maxiter, init=u0)
        return cntr, float(jm[-1]), int(p)
    cntr, _, jm = numpy_fcm(data, u0, m, error, maxiter)
    return cntr, float(jm[-1]), len(jm)


def median_time(fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def maxrss_mib() -> float:
    # ru_maxrss is KiB on Linux, bytes on macOS.
    scale = 1 / 1024 if sys.platform != "darwin" else 1 / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale


def main(argv: Sequence[str] | None = None) -> str:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    p.add_argument("--c", type=int, default=6)
    p.add_argument("--d", type=int, default=6)
    p.add_argument("--m", type=float, default=2.0)
    p.add_argument("--iters", type=int, default=30, help="iterations of the per-iteration timing")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--tol", type=float, default=1e-9, help="our relative tolerance on H")
    p.add_argument("--error", type=float, default=1e-7, help="baseline tolerance on ‖ΔU‖")
    p.add_argument("--max-iter", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/bench_clustering")
    args = p.parse_args(argv)

    lines = [
        f"# FCM benchmark, c={args.c}, m={args.m}, d={args.d}, float64, uniform points",
        f"# {datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}; {platform.machine()}, "
        f"{torch.get_num_threads()} torch threads, torch {torch.__version__}, "
        f"Python {platform.python_version()}, numpy {np.__version__}; baseline: {BASELINE}; "
        f"load average at start {os.getloadavg()[0]:.2f}",
        f"# per-iteration: {args.iters} iterations, tol 0; to convergence: ours rel tol "
        f"{args.tol:g} on H, baseline {args.error:g} on ‖ΔU‖; medians of {args.repeats}",
        "",
        f"{'N':>8} | {'ours ms/it':>10} {'base ms/it':>10} {'ratio':>6} | {'ours s conv':>11} "
        f"{'it':>4} {'base s conv':>11} {'it':>4} {'ratio':>6} | {'H ours':>14} {'H base':>14} "
        f"{'rel diff':>9} | {'ΔmaxRSS MiB':>11} {'N·c MiB':>8} {'N·N MiB':>9}",
    ]
    checks = []
    g = torch.Generator().manual_seed(args.seed)
    for N in sorted(args.sizes):
        Z = torch.rand(N, args.d, generator=g, dtype=torch.float64)
        init = Z[torch.randperm(N, generator=g)[: args.c]].clone()
        u0 = fcm_membership(Z, init, args.m).T.contiguous().numpy()  # same start for both
        data = np.ascontiguousarray(Z.numpy().T)

        # Warm-up outside the timings: first calls pay for thread-pool and allocator set-up.
        fcm(Z, init, m=args.m, tol=0.0, max_iter=2)
        baseline(data, u0, args.m, 0.0, 2)
        rss0 = maxrss_mib()
        t_ours, res = median_time(
            lambda Z=Z, init=init: fcm(Z, init, m=args.m, tol=0.0, max_iter=args.iters),
            args.repeats,
        )
        rss_ours = maxrss_mib() - rss0
        t_base, _ = median_time(
            lambda data=data, u0=u0: baseline(data, u0, args.m, 0.0, args.iters), args.repeats
        )
        per_ours, per_base = t_ours / res.n_iter, t_base / args.iters

        tc_ours, conv = median_time(
            lambda Z=Z, init=init: fcm(Z, init, m=args.m, tol=args.tol, max_iter=args.max_iter),
            args.repeats,
        )
        tc_base, (_, H_base, it_base) = median_time(
            lambda data=data, u0=u0: baseline(data, u0, args.m, args.error, args.max_iter),
            args.repeats,
        )
        H_ours = float(conv.objective[-1])
        rel = abs(H_ours - H_base) / abs(H_base)
        checks.append((N, rel))
        lines.append(
            f"{N:>8} | {per_ours * 1e3:>10.3f} {per_base * 1e3:>10.3f} "
            f"{per_base / per_ours:>6.2f} | "
            f"{tc_ours:>11.4f} {conv.n_iter:>4} {tc_base:>11.4f} {it_base:>4} "
            f"{tc_base / tc_ours:>6.2f} | {H_ours:>14.8f} {H_base:>14.8f} {rel:>9.2e} | "
            f"{rss_ours:>11.1f} {N * args.c * 8 / 2**20:>8.2f} {N * N * 8 / 2**20:>9.0f}"
        )
    lines.append("")
    lines.append(
        "ratio = baseline time / torchfuzzy time (higher: torchfuzzy faster); the two "
        "stopping rules differ, so 'conv' ratios include different iteration counts."
    )
    lines.append(
        "ΔmaxRSS: growth of the process's peak resident memory during our timed runs "
        "(0 when an earlier, larger peak already covers it)."
    )
    for N, rel in checks:
        verdict = "OK" if rel < 1e-6 else "MISMATCH"
        lines.append(
            f"check N={N}: same final objective within 1e-6 relative: {verdict} "
            f"(rel diff {rel:.2e})"
        )
    text = "\n".join(lines)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.txt").write_text(text + "\n")
    sys.stdout.write(text + "\n")
    return text


if __name__ == "__main__":
    main()
