"""Does the default fit depend on the units of the recordings? (issue 16)

Each DaISy recording is fitted as recorded and after a change of units of its signals — a scale
(u × 1e3, y × 1e-3: V → mV, mm → m), an output offset (y + 273.15: °C → K) and offsets on both
(u + 1000, y + 273.15) — under SPEC §5.3's protocol (``bench_accuracy.run_method``: first half
trains, second half tests, the test free run from the measured training data). Rows: the
default ``identify`` (the training means, and a constant term where it helps),
``identify(offset="auto")`` (which also tries the units' zero as operating point), and the ARX
peer (with and without a constant, numpy lstsq). The test fit % is itself independent of the
units of y, so a method whose fit does not depend on the units shows the same fit % in every
column, and a spread of 0 (to rounding) between its best and worst units.

    python scripts/bench_units.py [--data DIR] [--only NAME ...] [--out runs/bench_units] [--quick]

Writes OUT/metrics.json (strict JSON) and OUT/results.md (the table printed on stdout).
"""

from __future__ import annotations

import os

if __name__ == "__main__":  # one BLAS thread, as bench_accuracy (before numpy is imported)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_accuracy as ba

# name -> (input scale, input offset, output scale, output offset)
UNITS = {
    "as recorded": (1.0, 0.0, 1.0, 0.0),
    "u x1e3, y x1e-3": (1e3, 0.0, 1e-3, 0.0),
    "y + 273.15": (1.0, 0.0, 1.0, 273.15),
    "u + 1000, y + 273.15": (1.0, 1000.0, 1.0, 273.15),
}
# row label -> (bench_accuracy method, identify settings)
METHODS = {
    "fuzzy (default)": ("fuzzy", {}),
    "fuzzy offset=auto": ("fuzzy", {"offset": "auto"}),
    "arx": ("arx", {}),
}


def in_units(case: ba.Case, units: tuple[float, float, float, float]) -> ba.Case:
    su, du, sy, dy = units
    return case._replace(u=case.u * su + du, y=case.y * sy + dy)


def run(args: argparse.Namespace, argv: list[str]) -> dict[str, Any]:
    cases = ba.selected_recordings(args.data, args.only, "this benchmark")
    meta = ba.environment(argv, "scripts/bench_units.py")
    t_start = time.perf_counter()
    results = []
    for case in cases:
        for label, (method, settings) in METHODS.items():
            base = ba.QUICK if args.quick else ba.FULL
            grid = {**base, "fuzzy": {**base["fuzzy"], **settings}}
            row: dict[str, Any] = {"case": case.name, "method": label, "units": {}}
            for name, units in UNITS.items():
                out = ba.run_method(method, in_units(case, units), grid)
                keep = ("status", "fit", "alpha", "rules", "choice", "diverged_at", "reason")
                row["units"][name] = {k: out[k] for k in keep if k in out}
                shown = "—" if out.get("fit") is None else f"{out['fit']:.1f}"
                print(f"{case.name:<18} {label:<30} {name:<22} fit {shown}", file=sys.stderr,
                      flush=True)
            fits = [u.get("fit") for u in row["units"].values()]
            # The fit % points between the best and the worst units (None: one diverged).
            row["spread"] = (max(fits) - min(fits)) if None not in fits else None
            results.append(row)
    meta["wall_seconds"] = time.perf_counter() - t_start
    document = ba._strict({"meta": meta, "units": {k: list(v) for k, v in UNITS.items()},
                           "results": results})
    text = json.dumps(document, indent=2, allow_nan=False)
    table = markdown(results)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "metrics.json").write_text(text + "\n")
    (args.out / "results.md").write_text(table + "\n")
    print(table)
    return document


def markdown(results: list[dict[str, Any]]) -> str:
    head = "| recording | method | " + " | ".join(UNITS) + " | spread (points) |"
    lines = [head, "|---|---|" + "---:|" * (len(UNITS) + 1)]
    for row in results:
        cells = []
        for name in UNITS:
            r = row["units"][name]
            cells.append("diverged" if r.get("fit") is None else f"{r['fit']:.1f}")
        spread = "—" if row["spread"] is None else f"{row['spread']:.2g}"
        lines.append(f"| {row['case']} | {row['method']} | " + " | ".join(cells) + f" | {spread} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = ba.recordings_parser(__doc__, "runs/bench_units")
    parser.add_argument("--quick", action="store_true",
                        help="bench_accuracy's tiny grids and iteration counts (smoke test)")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    previous = torch.get_num_threads()
    torch.set_num_threads(ba.THREADS)
    try:
        return run(args, argv)
    finally:
        torch.set_num_threads(previous)


if __name__ == "__main__":
    main()
