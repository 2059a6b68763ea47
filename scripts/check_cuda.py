"""The short, prepared GPU check of issue 12: fit and simulate on a device, against the CPU.

Run where a GPU is lent (one command, a few minutes):

    python scripts/check_cuda.py                      # --device cuda
    python scripts/check_cuda.py --device cpu --length 2000 --fit-samples 300   # a dry run

1. The free run on the device, float64, one experiment of ``--length`` steps from rest: the
   recursion kernel and the autograd-recorded loop, without grad and forward + backward, timed
   (medians of ``--repeats``, synchronised) and compared with the same run on the CPU.
2. The default ``identify`` of the academic example (``--fit-samples`` samples) on the device and
   on the CPU: α̂, rule count, fit time and the test free-run fit of each.

Writes OUT/results.json (strict JSON) with the device's name; prints a table.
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

from torchfuzzy import academic_example, fit_percent, identify
from torchfuzzy import simulate as sim
from torchfuzzy._io import write_json_atomic
from torchfuzzy.model import FractionalTSModel


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _model(device: torch.device) -> FractionalTSModel:
    """A stable random 6-rule model (bench_simulate's), on ``device``."""
    g = torch.Generator().manual_seed(0)
    model = FractionalTSModel(1, 3, 3, alpha=0.6)
    model.set_rules(torch.randn(6, 6, generator=g, dtype=torch.float64),
                    torch.rand(6, generator=g, dtype=torch.float64) + 1.0)
    with torch.no_grad():
        model.consequent.theta.copy_(0.15 * torch.randn(6, 6, generator=g, dtype=torch.float64))
    u = torch.randn(1, 2000, 1, generator=g, dtype=torch.float64)
    model.fit_standardization(u, torch.randn(1, 2000, 1, generator=g, dtype=torch.float64))
    return model.to(device)


def _run(model: FractionalTSModel, u: torch.Tensor, grad: bool, recursion: bool) -> torch.Tensor:
    sim._RECURSION = recursion
    try:
        if not grad:
            with torch.no_grad():
                return model.simulate(u)
        model.zero_grad(set_to_none=True)
        out = model.simulate(u)
        out.square().sum().backward()
        return out.detach()
    finally:
        sim._RECURSION = True


def _timed(fn, repeats: int, device: torch.device) -> tuple[float, torch.Tensor]:
    fn()  # warm-up: kernels, caches
    times, out = [], None
    for _ in range(repeats):
        _sync(device)
        t0 = time.perf_counter()
        out = fn()
        _sync(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def simulate_rows(device: torch.device, length: int, repeats: int) -> list[dict]:
    cpu = torch.device("cpu")
    u = torch.randn(1, length, 1, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    rows = []
    for grad in (False, True):
        reference = _run(_model(cpu), u, grad, recursion=True)
        row: dict = {"length": length, "mode": "grad" if grad else "no-grad"}
        for name, recursion in (("recursion", True), ("loop", False)):
            model, u_dev = _model(device), u.to(device)
            seconds, out = _timed(lambda m=model, x=u_dev, r=recursion, g=grad: _run(m, x, g, r),
                                  repeats, device)
            row[f"{name}_s"] = seconds
            row[f"{name}_max_abs_diff_vs_cpu"] = float((out.cpu() - reference).abs().max())
        rows.append(row)
    return rows


def fit_rows(device: torch.device, n: int) -> list[dict]:
    u, y, _ = academic_example(2 * n, seed=1)
    rows = []
    for where in (torch.device("cpu"), device):
        t0 = time.perf_counter()
        model, _ = identify(u[:n], y[:n], device=where, progress=False)
        _sync(where)
        seconds = time.perf_counter() - t0
        with torch.no_grad():
            y_sim = model.simulate(u[None, n:, None].to(where), y_init=y[None, :n, None].to(where),
                                   u_init=u[None, :n, None].to(where))
        rows.append({
            "device": str(where),
            "alpha": float(model.alpha.detach()),
            "n_rules": int(model.n_rules),
            "fit_seconds": seconds,
            "test_fit_percent": float(fit_percent(y[n:], y_sim[0, :, 0].cpu())),
        })
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--device", default="cuda")
    p.add_argument("--length", type=int, default=10000, help="free-run steps")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--fit-samples", type=int, default=500, help="training samples of the fit")
    p.add_argument("--out", type=Path, default=Path("runs/check_cuda"))
    args = p.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("check_cuda: no CUDA device here (torch.cuda.is_available() is False); run it on a "
              "GPU machine, or pass --device cpu for a dry run", file=sys.stderr)
        return 2
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor()
    results = {
        "date": f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC",
        "device": str(device),
        "device_name": name or platform.machine(),
        "torch": torch.__version__,
        "simulate": simulate_rows(device, args.length, args.repeats),
        "fit": fit_rows(device, args.fit_samples),
    }
    print(f"{results['device_name']} ({device}), torch {torch.__version__}")
    for r in results["simulate"]:
        print(f"simulate T={r['length']} {r['mode']:>7}: recursion {r['recursion_s']:.4f} s, "
              f"loop {r['loop_s']:.4f} s, max|Δ| vs CPU {r['recursion_max_abs_diff_vs_cpu']:.1e}")
    for r in results["fit"]:
        print(f"fit on {r['device']:>6}: α̂ {r['alpha']:.4f}, {r['n_rules']} rules, "
              f"{r['fit_seconds']:.1f} s, test fit {r['test_fit_percent']:.2f} %")
    args.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out / "results.json", results)
    print(f"wrote {args.out / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
