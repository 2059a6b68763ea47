"""The paper's academic example (section 4.1, SPEC §5.1) end to end.

Generates the system's data (seeded), trains on the first 500 samples, tests on the last 500,
and writes ``metrics.json``, ``rules.md``/``rules.csv``, ``model.pt``, ``history.json`` and the
figures (paper Figs 3–5) into ``--out``.

    python scripts/academic_example.py [--out runs/academic_example] [--seed 1]
        [--noise-var 0.01] [--square-input] [--square inside|outside]
        [--input-features none|poly|partition|auto] [--no-default] [--tensorboard] [--quick]

Beside the paper's settings it reports what ``identify``'s defaults get on the same split (the
"default identify" row; ``metrics.json["beside"]``), unless ``--no-default``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torchfuzzy.datasets import SQUARES
from torchfuzzy.experiment import format_summary, run_academic
from torchfuzzy.identification.settings import INPUT_FEATURES


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=None,
                        help="output directory (default runs/academic_example[_u_and_u2])")
    parser.add_argument("--seed", type=int, default=1, help="seed of the data generator")
    parser.add_argument("--noise-var", type=float, default=0.01,
                        help="variance of the output noise (default 0.01, the paper's)")
    parser.add_argument("--square-input", action="store_true",
                        help="feed u² as a second input (φ then holds the true system's Δ[u²])")
    parser.add_argument("--square", choices=SQUARES, default="inside",
                        help="the data's u² term: inside Δ^α (Δ^α[u²], the SPEC's reading) or "
                        "outside it ((Δ^α u)²)")
    parser.add_argument("--input-features", choices=INPUT_FEATURES, default="none",
                        help="input features before Δ^α (poly: u, u², u³); none is the paper's φ")
    parser.add_argument("--no-default", action="store_true",
                        help="skip the fit with identify's defaults reported beside the paper's "
                        "settings (always skipped with --square-input)")
    parser.add_argument("--tensorboard", action="store_true", help="log to OUT/tensorboard")
    parser.add_argument("--quick", action="store_true", help="tiny iteration counts (smoke test)")
    args = parser.parse_args(argv)
    name = "academic_example" + ("_u_and_u2" if args.square_input else "")
    name += "" if args.square == "inside" else "_square_outside"
    name += "" if args.input_features == "none" else f"_{args.input_features}_features"
    out = args.out or Path("runs") / name
    result = run_academic(out, seed=args.seed, noise_var=args.noise_var,
                          square_input=args.square_input, square=args.square,
                          input_features=args.input_features, quick=args.quick,
                          tensorboard=args.tensorboard,
                          default_beside=not (args.no_default or args.square_input))
    print(format_summary(result))
    print(f"fit in {result['fit_seconds']:.2f} s; wrote {out}/metrics.json")
    return result


if __name__ == "__main__":
    main()
