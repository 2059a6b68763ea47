"""The ``torchfuzzy`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["main"]


def _demo(args: argparse.Namespace) -> int:
    from .experiment import format_summary, run_academic

    print("torchfuzzy demo: the paper's academic example (section 4.1), 1000 generated samples, "
          "the first 500 train, the last 500 test")
    result = run_academic(args.out, seed=args.seed, tensorboard=args.tensorboard,
                          quick=args.quick)
    print(format_summary(result))
    print(f"α̂ = {result['alpha']:.4f} (true 0.6), {result['n_rules']} rules, fit in "
          f"{result['fit_seconds']:.2f} s; results in {args.out}/")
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
    demo.add_argument("--tensorboard", action="store_true", help="log the fit to OUT/tensorboard")
    demo.add_argument("--quick", action="store_true", help="tiny iteration counts (smoke test)")
    demo.set_defaults(func=_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
