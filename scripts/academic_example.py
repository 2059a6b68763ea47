"""The paper's academic example (section 4.1, SPEC §5.1) end to end.

Generates the system's data (seeded), trains on the first 500 samples, tests on the last 500,
and writes ``metrics.json``, ``rules.md``/``rules.csv``, ``model.pt``, ``history.json`` and the
figures (paper Figs 3–5) into ``--out``.

    python scripts/academic_example.py [--out runs/academic_example] [--seed 1]
        [--noise-var 0.01] [--square-input] [--tensorboard] [--quick]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torchfuzzy.experiment import format_summary, run_academic


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=None,
                        help="output directory (default runs/academic_example[_u_and_u2])")
    parser.add_argument("--seed", type=int, default=1, help="seed of the data generator")
    parser.add_argument("--noise-var", type=float, default=0.01,
                        help="variance of the output noise (default 0.01, the paper's)")
    parser.add_argument("--square-input", action="store_true",
                        help="feed u² as a second input (φ then holds the true system's Δ[u²])")
    parser.add_argument("--tensorboard", action="store_true", help="log to OUT/tensorboard")
    parser.add_argument("--quick", action="store_true", help="tiny iteration counts (smoke test)")
    args = parser.parse_args(argv)
    out = args.out or Path("runs") / ("academic_example" + ("_u_and_u2" if args.square_input
                                                            else ""))
    result = run_academic(out, seed=args.seed, noise_var=args.noise_var,
                          square_input=args.square_input, quick=args.quick,
                          tensorboard=args.tensorboard)
    print(format_summary(result))
    print(f"fit in {result['fit_seconds']:.2f} s; wrote {out}/metrics.json")
    return result


if __name__ == "__main__":
    main()
