"""Markdown table of the reproduced results, read from ``runs/<name>/metrics.json``.

The README's results table is this script's output, pasted, so that no figure in it is typed by
hand:

    python scripts/results_table.py runs/academic_example runs/robot_arm ...
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _fit(block: dict, part: str, mode: str) -> str:
    m = block[part][mode]
    if m.get("fit") is None:  # diverged, or undefined (metrics.json says why)
        return "diverged" if m.get("diverged") else "n/a"
    return f"{m['fit']:.2f}"


def _range(block: dict, part: str, mode: str) -> str:
    value = block[part][mode].get("error_range")
    return "—" if value is None else f"[{value[0]:.3g}, {value[1]:.3g}]"


def table(run_dirs: list[Path]) -> str:
    lines = [
        "| run | model | α̂ | rules | params | test MSE (1-step) | test error range (1-step) "
        "| fit % 1-step train / test | fit % free run train / test | fit time |",
        "|---|---|---:|---:|---:|---:|---|---|---|---:|",
    ]
    for run in run_dirs:
        metrics = json.loads((run / "metrics.json").read_text())
        rows = [("fuzzy", metrics), *metrics.get("baselines", {}).items()]
        for label, block in rows:
            mse = block["test"]["prediction"]["mse"]
            mse_text = "n/a" if mse is None else f"{mse:.4g}"
            fit_time = f"{metrics['fit_seconds']:.1f} s" if label == "fuzzy" else ""
            lines.append(
                f"| {run.name if label == 'fuzzy' else ''} | {label.replace('_', ' ')} "
                f"| {block['alpha']:.3f} | {block['n_rules']} | {block['n_parameters']} "
                f"| {mse_text} | {_range(block, 'test', 'prediction')} "
                f"| {_fit(block, 'train', 'prediction')} / {_fit(block, 'test', 'prediction')} "
                f"| {_fit(block, 'train', 'simulation')} / {_fit(block, 'test', 'simulation')} "
                f"| {fit_time} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path, nargs="+", help="run directories with metrics.json")
    args = parser.parse_args(argv)
    text = table(args.runs)
    print(text)
    return text


if __name__ == "__main__":
    main()
