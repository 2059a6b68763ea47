"""The ``torchfuzzy`` command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["main"]


def _demo(args: argparse.Namespace) -> int:
    import torch

    from .datasets import academic_example, time_split
    from .functional import gl_difference
    from .metrics import report
    from .regressors import fractional_regressor

    u, y, y0 = academic_example(1000, seed=args.seed)
    (u_tr, y_tr), (u_te, y_te) = time_split(u, y)
    alpha = 0.6
    du = gl_difference(u, alpha)
    print(f"academic example (paper section 4.1): {len(u)} samples, seed {args.seed}")
    print(
        f"  output noise variance {float((y - y0).var()):.4f}, Δ^{alpha} u range "
        f"[{float(du.min()):.3f}, {float(du.max()):.3f}]"
    )
    # A one-rule fractional ARX on the paper's regressor at the true order, by least squares.
    phi_tr, t_tr = fractional_regressor(u_tr, y_tr, alpha, 3, 3)
    phi_te, t_te = fractional_regressor(u_te, y_te, alpha, 3, 3)
    theta = torch.linalg.lstsq(phi_tr[0], t_tr[0]).solution
    metrics = {
        "alpha": alpha,
        "train": {"prediction": report(t_tr[0], phi_tr[0] @ theta)},
        "test": {"prediction": report(t_te[0], phi_te[0] @ theta)},
    }
    mse_tr, mse_te = (metrics[p]["prediction"]["mse"] for p in ("train", "test"))
    print(f"  one-rule fractional ARX [3 3], α = {alpha}: one-step MSE train {mse_tr:.4f}, "
          f"test {mse_te:.4f}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    print(f"  wrote {args.out / 'metrics.json'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="torchfuzzy",
        description="Identify fractional-order systems with a Takagi–Sugeno fuzzy multi-model.",
    )
    parser.add_argument("--version", action="version", version=f"torchfuzzy {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    demo = sub.add_parser(
        "demo",
        help="the paper's academic example end to end",
        description="Run the paper's academic example (section 4.1) on data "
        "the package generates itself.",
    )
    demo.add_argument(
        "--out", type=Path, default=Path("runs/demo"), help="output directory (default: runs/demo)"
    )
    demo.add_argument("--seed", type=int, default=1, help="seed of the data generator")
    demo.set_defaults(func=_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
