"""The DaISy flexible robot arm (paper section 4.2, SPEC §5.2) end to end.

Trains on the first 512 samples and tests on the last 512, with the paper's orders na = 3,
nb = 5 by default, and writes ``metrics.json``, the rule tables, the model and the figures
(paper Figs 6–9) into ``--out``. The recording is not shipped: pass its path, or keep it at
``../shared/data/daisy/robot_arm.txt`` beside the project.

    python scripts/robot_arm.py [DATA] [--out runs/robot_arm] [--na 3] [--nb 5] [--rules auto]
        [--bias] [--no-default] [--tensorboard] [--quick]

Beside the paper's settings it reports what ``identify``'s defaults get on the same split (the
"default identify" row; ``metrics.json["beside"]``), unless ``--no-default``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torchfuzzy import load_daisy
from torchfuzzy.experiment import PAPER_SETTINGS, QUICK_SETTINGS, format_summary, run_experiment

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "daisy" / (
    "robot_arm.txt")


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("data", type=Path, nargs="?", default=DEFAULT_DATA,
                        help=f"the DaISy robot_arm text file (default {DEFAULT_DATA})")
    parser.add_argument("--out", type=Path, default=Path("runs/robot_arm"))
    parser.add_argument("--na", type=int, default=3)
    parser.add_argument("--nb", type=int, default=5)
    parser.add_argument("--rules", default="auto", help="'auto' or a number of rules")
    parser.add_argument("--alpha0", type=float, default=0.5)
    parser.add_argument("--bias", action="store_true", help="a constant term in every rule")
    parser.add_argument("--no-default", action="store_true",
                        help="skip the fit with identify's defaults reported beside the paper's "
                        "settings")
    parser.add_argument("--tensorboard", action="store_true", help="log to OUT/tensorboard")
    parser.add_argument("--quick", action="store_true", help="tiny iteration counts (smoke test)")
    args = parser.parse_args(argv)
    u, y = load_daisy(args.data)
    rules = args.rules if args.rules == "auto" else int(args.rules)
    settings = {**PAPER_SETTINGS, "na": args.na, "nb": args.nb, "rules": rules,
                "alpha0": args.alpha0,
                "bias": args.bias, **(QUICK_SETTINGS if args.quick else {})}
    result = run_experiment(u, y, args.out, name="robot_arm", settings=settings,
                            tensorboard=args.tensorboard, input_names=["torque"],
                            extra={"data": str(args.data)},
                            beside=None if args.no_default else dict(
                                QUICK_SETTINGS if args.quick else {}))
    print(format_summary(result))
    lo, hi = result["test"]["prediction"]["error_range"]
    print(f"test one-step error range [{lo:.4f}, {hi:.4f}]; fit in {result['fit_seconds']:.2f} s; "
          f"wrote {args.out}/metrics.json")
    return result


if __name__ == "__main__":
    main()
