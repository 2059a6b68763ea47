"""Benchmark of the Grünwald–Letnikov difference (forward, and forward+backward w.r.t. α).

Compares, in one run and on the same float64 data, ``torchfuzzy.gl_difference`` with
- a plain numpy O(T²) loop over k (T <= 1e4), and
- ``scipy.signal.fftconvolve`` of the same GL weights (the weights computed outside the timer,
  so scipy is timed on the convolution alone while torchfuzzy's time includes its weights).
Prints medians of repeats, the ratios, and checks that the answers agree.

    python scripts/bench_gl.py [--repeats 7] [--out runs/bench_gl]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from torchfuzzy import gl_difference, gl_weights
from torchfuzzy.experiment import write_json_atomic


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def numpy_loop(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    y = np.empty_like(x)
    for k in range(len(x)):
        y[k] = np.dot(w[: k + 1], x[k::-1])
    return y


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--sizes", type=int, nargs="+", default=[10**3, 10**4, 10**5, 10**6])
    parser.add_argument("--alpha", type=float, default=0.6)
    parser.add_argument("--out", type=Path, default=Path("runs/bench_gl"))
    args = parser.parse_args(argv)

    from scipy.signal import fftconvolve

    torch.set_num_threads(torch.get_num_threads())
    rng = np.random.default_rng(0)
    rows = []
    for T in args.sizes:
        x_np = rng.standard_normal(T)
        x = torch.from_numpy(x_np)
        alpha = torch.tensor(args.alpha, dtype=torch.float64, requires_grad=True)
        w_np = gl_weights(args.alpha, T).numpy()

        def forward(x=x, alpha=alpha):
            with torch.no_grad():
                return gl_difference(x, alpha)

        def forward_backward(x=x, alpha=alpha):
            alpha.grad = None
            gl_difference(x, alpha).sum().backward()

        def scipy_fft(x_np=x_np, w_np=w_np, T=T):
            return fftconvolve(x_np, w_np)[:T]

        t_fwd = median_time(forward, args.repeats)
        t_fb = median_time(forward_backward, args.repeats)
        t_scipy = median_time(scipy_fft, args.repeats)
        ours = forward().numpy()
        ref = scipy_fft()
        err_scipy = float(np.max(np.abs(ours - ref)) / np.max(np.abs(ref)))
        t_loop = err_loop = None
        if T <= 10**4:
            t_loop = median_time(
                lambda x_np=x_np, w_np=w_np: numpy_loop(x_np, w_np), max(1, args.repeats // 3)
            )
            loop = numpy_loop(x_np, w_np)
            err_loop = float(np.max(np.abs(ours - loop)) / np.max(np.abs(loop)))
        rows.append(
            {
                "T": T,
                "forward_s": t_fwd,
                "forward_backward_s": t_fb,
                "scipy_fftconvolve_s": t_scipy,
                "numpy_loop_s": t_loop,
                "fwd_over_scipy": t_fwd / t_scipy,
                "fwdbwd_over_fwd": t_fb / t_fwd,
                "loop_over_fwd": None if t_loop is None else t_loop / t_fwd,
                "max_rel_err_vs_scipy": err_scipy,
                "max_rel_err_vs_loop": err_loop,
            }
        )

    lines = [
        f"machine: {platform.machine()}, {torch.get_num_threads()} torch threads, "
        f"torch {torch.__version__}, numpy {np.__version__}, Python {platform.python_version()}",
        f"{'T':>8} {'fwd ms':>9} {'fwd+bwd ms':>11} {'scipy ms':>9} {'np loop ms':>11} "
        f"{'fwd/scipy':>9} {'fb/fwd':>7} {'loop/fwd':>9} {'err scipy':>10} {'err loop':>9}",
    ]
    for r in rows:
        loop_ms = "-" if r["numpy_loop_s"] is None else f"{1e3 * r['numpy_loop_s']:.2f}"
        loop_ratio = "-" if r["loop_over_fwd"] is None else f"{r['loop_over_fwd']:.0f}x"
        err_loop = "-" if r["max_rel_err_vs_loop"] is None else f"{r['max_rel_err_vs_loop']:.1e}"
        lines.append(
            f"{r['T']:>8} {1e3 * r['forward_s']:>9.3f} {1e3 * r['forward_backward_s']:>11.3f} "
            f"{1e3 * r['scipy_fftconvolve_s']:>9.3f} {loop_ms:>11} {r['fwd_over_scipy']:>9.2f} "
            f"{r['fwdbwd_over_fwd']:>7.2f} {loop_ratio:>9} {r['max_rel_err_vs_scipy']:>10.1e} "
            f"{err_loop:>9}"
        )
    agree = all(r["max_rel_err_vs_scipy"] < 1e-12 for r in rows) and all(
        r["max_rel_err_vs_loop"] is None or r["max_rel_err_vs_loop"] < 1e-12 for r in rows
    )
    lines.append(f"answers agree to 1e-12: {agree}")
    text = "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.txt").write_text(text + "\n")
    write_json_atomic(args.out / "results.json", rows)
    return {"rows": rows, "agree": agree}


if __name__ == "__main__":
    main()
