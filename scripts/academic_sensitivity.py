"""How much of the academic example's test fit can an estimate of α keep? The true system, every
coefficient exact and only α moved off 0.6, scored on the test half.

For each seed the system is simulated from rest over the seed's whole input with α = 0.6 + δ
(``academic_example(..., alpha=0.6 + δ)``: the same input and noise draws) and its noise-free
output is scored against the measured one (true α) on the last half: at δ = 0 this is the noise
ceiling of ``scripts/bench_accuracy.py``, the true system's own score. Where the fit falls fast
with |δ| the test half lies near the edge of the system's basin (the product term makes it only
locally stable), and no model whose α is off by that much, however good the rest of it, reaches
the ceiling; "diverged" is a run that leaves the basin (``academic_example`` refuses it). This
separates what issue 11's fit target (≥ 85 % on the test part) asks of the data from what it
asks of the method.

    python scripts/academic_sensitivity.py [--seeds 1-5] [--n 1000] [--noise-var 0.01]
        [--deltas=-0.03,-0.02,...] [--threshold 85] [--out runs/academic_sensitivity]

Writes OUT/metrics.json (per seed the fit at every δ, the ceiling, the δ range around 0 where
the fit stays at or above ``--threshold`` and within 1 point of the ceiling) and OUT/results.md
(the table).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch

import torchfuzzy

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_accuracy as ba
from alpha_spread import TRUE_ALPHA, seeds_arg

DELTAS = (-0.03, -0.02, -0.015, -0.01, -0.005, 0.0, 0.005, 0.01, 0.015, 0.02, 0.03)
# The band "within 1 point of the ceiling": how far α may be off and the fit hardly notice.
NEAR_CEILING = 1.0


def floats_arg(text: str) -> list[float]:
    """``"-0.01,0,0.01"``: a sorted list that holds 0 (the ceiling)."""
    values = sorted({float(p) + 0.0 for p in text.split(",")} | {0.0})  # -0 is 0
    if any(not math.isfinite(v) or abs(v) >= TRUE_ALPHA for v in values):
        raise argparse.ArgumentTypeError(f"deltas must lie in (-{TRUE_ALPHA}, {TRUE_ALPHA})")
    return values


def half_fits(seed: int, n: int, noise_var: float, deltas: list[float]) -> dict[str, float | None]:
    """The test-half fit % of the true system at α = 0.6 + δ for each δ (``None``: it left the
    basin). ``academic_example`` draws the input, then the noise, from the seed, so every run
    shares both and only α differs."""
    _, y, true_y0 = torchfuzzy.academic_example(n, seed, noise_var)
    half = n // 2
    out: dict[str, float | None] = {}
    for delta in deltas:
        y0 = true_y0
        if delta:
            try:
                _, _, y0 = torchfuzzy.academic_example(n, seed, noise_var,
                                                       alpha=TRUE_ALPHA + delta)
            except ValueError:  # out of the basin within n samples
                out[f"{delta:g}"] = None
                continue
        out[f"{delta:g}"] = float(torchfuzzy.fit_percent(y[half:], y0[half:]))
    return out


def band(fits: dict[str, float | None], floor: float) -> list[float]:
    """The widest run of grid δ around 0 whose fit is at least ``floor``: ``[low, high]``
    (``[0, 0]`` where only the true order gets there; ``[]`` where not even it does)."""
    deltas = sorted(float(d) for d in fits)
    ok = [fits[f"{d:g}"] is not None and fits[f"{d:g}"] >= floor for d in deltas]
    centre = deltas.index(0.0)
    if not ok[centre]:
        return []
    lo = hi = centre
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    while hi < len(deltas) - 1 and ok[hi + 1]:
        hi += 1
    return [deltas[lo], deltas[hi]]


def table(results: dict[str, dict], deltas: list[float], threshold: float) -> str:
    head = " | ".join(f"δ {d:+g}" if d else "ceiling" for d in deltas)
    lines = [f"| seed | {head} | δ within 1 of ceiling | δ at ≥ {threshold:g} % |",
             "|---" * (len(deltas) + 3) + "|"]

    def span(b: list[float]) -> str:
        if not b:
            return "none"
        return "0 only" if b == [0.0, 0.0] else " … ".join(f"{v:+g}" if v else "0" for v in b)

    for seed, r in results.items():
        cells = " | ".join("diverged" if r["fit"][f"{d:g}"] is None else f"{r['fit'][f'{d:g}']:.1f}"
                           for d in deltas)
        lines.append(f"| {seed} | {cells} | {span(r['near_ceiling'])} | {span(r['above'])} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=seeds_arg, default=seeds_arg("1-5"))
    p.add_argument("--n", type=int, default=1000, help="samples per seed (the last half tests)")
    p.add_argument("--noise-var", type=float, default=0.01,
                   help="variance of the output noise (default 0.01, the paper's)")
    p.add_argument("--deltas", type=floats_arg, default=list(DELTAS),
                   help="offsets δ of α from 0.6, comma-separated, as --deltas=-0.01,0.01 (a "
                   "leading minus needs the =; 0 is always added)")
    p.add_argument("--threshold", type=float, default=85.0,
                   help="the fit %% whose δ range is reported (default 85, issue 11's target)")
    p.add_argument("--out", type=Path, default=Path("runs/academic_sensitivity"))
    args = p.parse_args(argv)
    if args.n < 4 or args.noise_var < 0:
        p.error("--n must be at least 4 and --noise-var non-negative")
    started = time.perf_counter()
    results: dict[str, dict] = {}
    for seed in args.seeds:
        try:
            fits = half_fits(seed, args.n, args.noise_var, args.deltas)
        except ValueError as err:  # the true system itself leaves the basin
            print(f"seed {seed}: skipped ({err})", flush=True)
            continue
        ceiling = fits["0"]
        results[str(seed)] = {"fit": fits, "ceiling": ceiling,
                              "near_ceiling": band(fits, ceiling - NEAR_CEILING),
                              "above": band(fits, args.threshold)}
    text = table(results, args.deltas, args.threshold)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {**ba.environment(sys.argv[1:] if argv is None else argv,
                             "scripts/academic_sensitivity.py"),
            "seconds": time.perf_counter() - started, "n": args.n, "noise_var": args.noise_var,
            "true_alpha": TRUE_ALPHA, "threshold": args.threshold, "torch": torch.__version__}
    (args.out / "metrics.json").write_text(json.dumps({"meta": meta, "results": results},
                                                      indent=2))
    (args.out / "results.md").write_text(text + "\n")
    return results


if __name__ == "__main__":
    main()
