"""How precisely can α be recovered on the academic example at all? The spread of α̂ over seeds
when the model class holds the system exactly, which no structure search can beat.

The fit is ``identify`` given the system's own structure (na = nb = 2, delay 1, the u² input
feature, the output product, one rule, no constant; SPEC §5.1), on the first half of each
seed's 1000 samples, with the paper's output noise (variance 0.01) and without, around the
training means (the default operating point) and around the units' zero (where the system
rests). Issue 11 asks |α̂ − 0.6| <= 0.03 on each of seeds 1–5 with the noise and <= 0.01
without: this says how often the best possible estimate meets that. With ``--structure
default`` the fit is ``identify`` with its defaults instead (structure, basis, products, rules
and operating point all chosen on the training part), the same seeds with and without noise:
what a user gets. ``--refit`` adds ``refit=True`` to either: α, widths and θ refined at the end
on the free-run error of every training row (the output-error estimate).

    python scripts/alpha_spread.py [--seeds 1-20] [--n 1000] [--structure true|default]
        [--refit] [--out runs/alpha_spread]

Each fit also reports α̂'s standard error on its training half (``history.alpha_uncertainty``):
per setting the table gives their mean beside the spread of α̂, and how many 95 % intervals hold
the true order, which says whether the reported error can be trusted.

Writes OUT/metrics.json (every α̂ and standard error, and per setting the mean, standard
deviation, mean standard error, the intervals that hold 0.6, the count within the tolerance,
seeds 1–5 alone) and OUT/results.txt (the printed table).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
import warnings
from datetime import datetime, timezone
from pathlib import Path

import torch

import torchfuzzy

TRUE_ALPHA = 0.6
# The system's own structure as identify settings (one rule: the consequents are the system).
TRUE_STRUCTURE = {"na": 2, "nb": 2, "nk": 1, "rules": 1, "input_features": "poly",
                  "feature_degree": 2, "output_products": True, "bias": False}
# (noise variance, issue 11's tolerance on |α̂ - 0.6|)
NOISE = {"paper noise": (0.01, 0.03), "no noise": (0.0, 0.01)}
OFFSETS = ("mean", "none")
# --structure: the settings of each fit, and the operating points it is run around ("auto":
# identify's own choice)
STRUCTURES = {"true": (TRUE_STRUCTURE, OFFSETS), "default": ({}, ("auto",))}
ISSUE_SEEDS = (1, 2, 3, 4, 5)


def seeds_arg(text: str) -> list[int]:
    """``"1-20"`` or ``"1,4,7"``."""
    if "-" in text:
        lo, hi = (int(p) for p in text.split("-", 1))
        return list(range(lo, hi + 1))
    return [int(p) for p in text.split(",")]


def estimate(
    seed: int, n: int, noise_var: float, offset: str, settings: dict = TRUE_STRUCTURE
) -> tuple[float, dict] | None:
    """α̂ of ``identify(..., **settings)`` on the first half and its standard error there
    (``history.alpha_uncertainty``); ``None`` where the seed's input drives the system out of
    its basin within ``n`` samples (``academic_example`` refuses it)."""
    try:
        u, y, _ = torchfuzzy.academic_example(n, seed, noise_var)
    except ValueError:
        return None
    half = n // 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, history = torchfuzzy.identify(u[:half], y[:half], offset=offset, progress=False,
                                             **settings)
    return float(model.alpha.detach()), history.alpha_uncertainty


def summary(fits: dict[int, tuple[float, dict] | None], tolerance: float) -> dict:
    """Per setting: every α̂, their mean and standard deviation, how many lie within the
    tolerance; the mean standard error the fits reported, and how many 95 % intervals hold
    the true order (where the class holds the system, the sd and the mean standard error
    should agree, and about 95 % should)."""
    alphas = {s: None if f is None else f[0] for s, f in fits.items()}
    kept = {s: a for s, a in alphas.items() if a is not None}
    values = list(kept.values())
    within = [s for s, a in kept.items() if abs(a - TRUE_ALPHA) <= tolerance]
    issue = {s: kept.get(s) for s in ISSUE_SEEDS if s in alphas}
    spreads = [f[1] for f in fits.values() if f is not None and f[1]["se"] is not None]
    return {
        "alpha": {str(s): a for s, a in alphas.items()},
        "n_seeds": len(values),
        "mean": statistics.mean(values) if values else None,
        "sd": statistics.stdev(values) if len(values) > 1 else None,
        "tolerance": tolerance,
        "within": len(within),
        "issue_seeds": {str(s): a for s, a in issue.items()},
        "issue_seeds_within": sum(
            a is not None and abs(a - TRUE_ALPHA) <= tolerance for a in issue.values()
        ),
        "se": {str(s): None if f is None else f[1]["se"] for s, f in fits.items()},
        "mean_se": statistics.mean(f["se"] for f in spreads) if spreads else None,
        "n_se": len(spreads),
        "covered": sum(f["ci95"][0] <= TRUE_ALPHA <= f["ci95"][1] for f in spreads),
    }


def table(results: dict) -> str:
    lines = ["| noise | operating point | seeds | mean α̂ | sd | mean se | 95 % holds 0.6 | "
             "within tol. | seeds 1–5 (within) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for key, r in results.items():
        noise, offset = key.split(" / ")
        issue = ", ".join("—" if a is None else f"{a:.3f}" for a in r["issue_seeds"].values())
        sd = "—" if r["sd"] is None else f"{r['sd']:.4f}"
        mean = "—" if r["mean"] is None else f"{r['mean']:.4f}"
        se = "—" if r["mean_se"] is None else f"{r['mean_se']:.4f}"
        lines.append(
            f"| {noise} | {offset} | {r['n_seeds']} | {mean} | {sd} | {se} | "
            f"{r['covered']}/{r['n_se']} | {r['within']}/"
            f"{r['n_seeds']} (±{r['tolerance']}) | {issue} ({r['issue_seeds_within']}/"
            f"{len(r['issue_seeds'])}) |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=seeds_arg, default=seeds_arg("1-20"))
    p.add_argument("--n", type=int, default=1000, help="samples per seed (half train)")
    p.add_argument("--structure", choices=sorted(STRUCTURES), default="true",
                   help="the system's own structure, or identify's defaults (module docstring)")
    p.add_argument("--refit", action="store_true",
                   help="identify(..., refit=True): the output-error estimate on every row")
    p.add_argument("--out", type=Path, default=Path("runs/alpha_spread"))
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    started = time.perf_counter()
    settings, offsets = STRUCTURES[args.structure]
    if args.refit:
        settings = {**settings, "refit": True}
    results = {}
    for name, (noise_var, tolerance) in NOISE.items():
        for offset in offsets:
            fits = {s: estimate(s, args.n, noise_var, offset, settings) for s in args.seeds}
            results[f"{name} / {offset}"] = summary(fits, tolerance)
            print(f"{name}, offset={offset}: done", flush=True)
    text = table(results)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {"command": "python scripts/alpha_spread.py",
            "argv": sys.argv[1:] if argv is None else argv,
            "date_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "machine": f"{platform.machine()}, {platform.processor() or 'cpu'}",
            "torch": torch.__version__, "seconds": time.perf_counter() - started,
            "structure": STRUCTURES[args.structure][0] or "identify's defaults",
            "refit": args.refit, "n": args.n}
    (args.out / "metrics.json").write_text(json.dumps({"meta": meta, "results": results},
                                                      indent=2))
    (args.out / "results.txt").write_text(text + "\n")
    return results


if __name__ == "__main__":
    main()
