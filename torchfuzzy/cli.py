"""The ``torchfuzzy`` command line: ``demo``, ``fit``, ``evaluate`` and ``simulate``.

- ``demo`` runs the paper's academic example on data the package generates.
- ``fit DATA --out DIR`` fits a model to a user's recording (first part trains, the rest tests)
  and writes what :func:`torchfuzzy.run_experiment` writes.
- ``evaluate MODEL DATA`` reports one-step and free-run metrics of a saved model on a new file.
- ``simulate MODEL DATA --out FILE`` writes the free-run output as CSV.

Data files are whatever :func:`torchfuzzy.load_table` reads (text/CSV with or without a header,
``.npz``, ``.mat``); columns are chosen by index or header name. Bad arguments, unreadable files
and bad columns end with one line ``torchfuzzy: error: …`` on stderr and exit status 2; a free
run that diverges in ``simulate`` exits with 1. Results are never overwritten without ``--force``,
and every file is written through a temporary file and a rename.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

__all__ = ["build_parser", "main"]

PROG = "torchfuzzy"
EXIT_USAGE = 2


class CLIError(Exception):
    """A user error the command line reports as one line with exit status 2."""


# -- argument types --------------------------------------------------------------------------
def _columns(text: str) -> list[str]:
    items = [c.strip() for c in text.split(",")]
    if not text.strip() or any(not c for c in items):
        raise argparse.ArgumentTypeError(
            f"expected a comma-separated list of column indices or header names, got {text!r}"
        )
    return items


def _nonneg_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return value


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(
            f"expected a number strictly between 0 and 1, got {text!r}"
        )
    return value


# -- shared helpers --------------------------------------------------------------------------
def _check_device(name: str) -> str:
    import torch

    if name.startswith("cuda") and not torch.cuda.is_available():
        raise CLIError(f"--device {name}: CUDA is not available on this machine; use --device cpu")
    return name


def _refuse_overwrite(paths: Sequence[Path], force: bool) -> None:
    existing = [p for p in paths if p.exists()]
    if existing and not force:
        raise CLIError(
            f"{existing[0]} already exists; choose another output or pass --force to overwrite it"
        )


def _select(
    table: Any,
    inputs: list[str] | None,
    output: str | None,
    *,
    n_inputs: int | None = None,
    output_optional: bool = False,
) -> tuple[Any, Any, list[str], str | None]:
    """The input and output columns of a table as ``(u, y, input_names, output_name)``.

    The output defaults to the last column that is not an input. With ``output_optional`` and a
    table of exactly ``n_inputs`` columns (and no ``--output``), there is no output (y ``None``).
    """
    import torch

    n_cols = table.data.shape[1]
    in_idx = None if inputs is None else [table.index(c) for c in inputs]
    if output is not None:
        out_idx: int | None = table.index(output)
    elif output_optional and n_inputs is not None and n_cols == n_inputs and in_idx is None:
        out_idx = None
    else:
        free = [i for i in range(n_cols) if in_idx is None or i not in in_idx]
        if not free:
            raise CLIError(f"{table.path}: every column is an input; name the output with --output")
        out_idx = free[-1]
    if in_idx is None:
        in_idx = [i for i in range(n_cols) if i != out_idx]
    if len(set(in_idx)) != len(in_idx):
        raise CLIError(f"--inputs names a column twice: {inputs}")
    if out_idx is not None and out_idx in in_idx:
        raise CLIError(
            f"column {out_idx} is both an input and the output; change --inputs or --output"
        )
    if not in_idx:
        raise CLIError(
            f"{table.path}: needs at least one input column besides the output "
            f"(it has {n_cols} column(s))"
        )
    if n_inputs is not None and len(in_idx) != n_inputs:
        raise CLIError(
            f"the model has {n_inputs} input(s) but {len(in_idx)} input column(s) were selected "
            f"from {table.path} (columns {in_idx}); choose them with --inputs"
        )

    def name(i: int, default: str) -> str:
        return table.columns[i] if len(table.columns) == n_cols else default

    u = table.data[:, in_idx]
    y = None if out_idx is None else table.data[:, out_idx]
    names = [name(i, "u" if len(in_idx) == 1 else f"u{j + 1}") for j, i in enumerate(in_idx)]
    return u.to(torch.float64), y, names, None if out_idx is None else name(out_idx, "y")


def _load_model(path: Path, device: str) -> Any:
    from .model import FractionalTSModel

    if not path.is_file():
        raise CLIError(
            f"no such model file: {path} (fit one with 'torchfuzzy fit DATA --out DIR',"
            " which writes DIR/model.pt)"
        )
    model = FractionalTSModel.load(str(path), map_location=device)
    if model.n_rules is None:
        raise CLIError(f"{path}: the model has no rules (it was saved before fitting)")
    return model.requires_grad_(False)


def _warmup(args: argparse.Namespace, model: Any, n: int, default: int, *, allow_rest: bool) -> int:
    w = default if args.warmup is None else args.warmup
    if (w == 0 and not allow_rest) or 0 < w < model.max_lag or w > n - 1:
        rest = "0 (start at rest) or " if allow_rest else ""
        raise CLIError(
            f"--warmup {w}: give {rest}{model.max_lag} (the model's max_lag) to {n - 1} "
            f"samples for this {n}-sample file"
        )
    return w


def _add_columns(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--inputs",
        type=_columns,
        metavar="COLS",
        help="input columns, a comma list of indices (from 0) or header names "
        "(default: every column but the output)",
    )
    p.add_argument(
        "--output",
        metavar="COL",
        help="output column, an index or a header name (default: the last column "
        "that is not an input)",
    )
    p.add_argument(
        "--key",
        metavar="NAME",
        help="the array to read inside a .npz or .mat archive (default: the only table in it)",
    )


def _setting_names() -> list[str]:
    from .identification.settings import setting_fields

    return [name for name, *_ in setting_fields()]


def _add_settings(p: argparse.ArgumentParser) -> None:
    """One flag per identification setting, generated from its declaration (type, default,
    choices, help), grouped by stage: a new setting needs no edit here."""
    from .identification.settings import GROUPS, Choice, Flag, setting_fields

    groups = {key: p.add_argument_group(title) for key, title in GROUPS.items()}
    for name, default, kind, group, text in setting_fields():
        flag = "--" + name.replace("_", "-")
        target = groups[group]
        if isinstance(kind, Flag):
            target.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=default, help=text
            )
        elif isinstance(kind, Choice):
            target.add_argument(flag, choices=kind.options, default=default, help=text)
        else:
            target.add_argument(
                flag, type=kind.parse, default=default, metavar=kind.metavar, help=text
            )


def _add_saved_model_io(p: argparse.ArgumentParser, warmup_help: str) -> None:
    """The arguments 'evaluate' and 'simulate' share: a saved model, data, columns, warm-up."""
    p.add_argument("model", type=Path, metavar="MODEL", help="a model.pt written by 'fit'")
    p.add_argument("data", type=Path, metavar="DATA", help="data file, as for 'fit'")
    _add_columns(p)
    p.add_argument("--warmup", type=_nonneg_int, metavar="N", help=warmup_help)
    p.add_argument("--device", default="cpu", metavar="cpu|cuda", help="where to run the model")


# -- commands --------------------------------------------------------------------------------
def _demo(args: argparse.Namespace) -> int:
    from .experiment import format_summary, run_academic

    print(
        "torchfuzzy demo: the paper's academic example (section 4.1), 1000 generated samples, "
        "the first 500 train, the last 500 test"
    )
    result = run_academic(args.out, seed=args.seed, tensorboard=args.tensorboard, quick=args.quick)
    print(format_summary(result))
    print(
        f"α̂ = {result['alpha']:.4f} (true 0.6), {result['n_rules']} rules, fit in "
        f"{result['fit_seconds']:.2f} s; results in {args.out}/"
    )
    print(
        "note: with the paper's regressor the one-step cost falls as α → 0 (the system's "
        "Δ^α[u²] terms are not in its span; see alpha_profile in metrics.json and the README's "
        "Results); 'python scripts/academic_example.py --square-input' adds u² as an input "
        "and recovers α"
    )
    return 0


def _fit(args: argparse.Namespace) -> int:
    from .datasets import load_table
    from .experiment import format_summary, run_experiment

    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise CLIError(f"--out {out} exists and is not a directory")
    _refuse_overwrite([out / "metrics.json", out / "model.pt"], args.force)
    device = _check_device(args.device)
    table = load_table(args.data, key=args.key)
    u, y, input_names, output_name = _select(table, args.inputs, args.output)
    settings: dict[str, Any] = {name: getattr(args, name) for name in _setting_names()}
    settings["device"] = device
    print(
        f"torchfuzzy fit: {args.data} ({u.shape[0]} samples), inputs {input_names}, output "
        f"{output_name!r}; the first {args.train_fraction:g} trains, the rest tests"
    )
    result = run_experiment(
        u,
        y,
        out,
        name=Path(args.data).stem,
        train_fraction=args.train_fraction,
        settings=settings,
        baselines=not args.no_baselines,
        tensorboard=args.tensorboard,
        input_names=input_names,
        plots=not args.no_plots,
        extra={
            "data": {
                "path": str(args.data),
                "inputs": input_names,
                "output": output_name,
                "n_samples": int(u.shape[0]),
            }
        },
    )
    print(format_summary(result))
    st = result["structure"]
    print(
        f"structure na={st['na']} nb={st['nb']} nk={st['nk']}, operating point "
        f"u0={[round(v, 6) for v in st['operating_point']['u0']]} "
        f"y0={st['operating_point']['y0']:.6g}; α̂ = {result['alpha']:.4f}, "
        f"{result['n_rules']} rules, fit in {result['fit_seconds']:.2f} s; results in {out}/"
    )
    if result["test"]["simulation"].get("diverged"):
        print(
            f"warning: the model's free run diverges on the test part (step "
            f"{result['test']['simulation']['diverged_at_step']}); do not use it as a plant model"
        )
    return 0


def _metrics(model: Any, u: Any, y: Any, warmup: int) -> dict[str, Any]:
    import torch

    from .experiment import _simulate_report
    from .metrics import report

    k0 = model.max_lag
    with torch.no_grad():
        y_pred = model(u, y)[:, warmup - k0 :]
        pred = report(y[:, warmup:], y_pred)
        history = (u[:, :warmup], y[:, :warmup]) if warmup else (None, None)
        sim, _ = _simulate_report(model, u[:, warmup:], y[:, warmup:], *history)
    return {"prediction": pred, "simulation": sim}


def _evaluate(args: argparse.Namespace) -> int:
    from .datasets import load_table

    model = _load_model(args.model, _check_device(args.device))
    table = load_table(args.data, key=args.key)
    u, y, _, output_name = _select(table, args.inputs, args.output, n_inputs=model.n_inputs)
    n = u.shape[0]
    warmup = _warmup(args, model, n, model.max_lag, allow_rest=False)
    like = {"dtype": model.dtype, "device": model.device}
    u_t, y_t = u[None].to(**like), y[None, :, None].to(**like)
    result = {
        "model": str(args.model),
        "data": str(args.data),
        "n_samples": n,
        "warmup": warmup,
        "n_evaluated": n - warmup,
        "alpha": float(model.alpha),
        "n_rules": int(model.n_rules),
        "max_lag": model.max_lag,
        **_metrics(model, u_t, y_t, warmup),
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(
        f"torchfuzzy evaluate: {args.model} on {args.data} (output {output_name!r}); "
        f"{n} samples, the first {warmup} are warm-up, metrics on the last {n - warmup}"
    )
    print(f"α̂ = {result['alpha']:.4f}, {result['n_rules']} rules")
    print(f"{'mode':<12} {'fit %':>8} {'MSE':>11} {'RMSE':>11}   error range")
    for mode in ("prediction", "simulation"):
        m = result[mode]
        if m.get("diverged"):
            print(f"{mode:<12} diverged at step {m['diverged_at_step']} after the warm-up")
            continue
        lo, hi = m["error_range"]
        print(
            f"{mode:<12} {m['fit']:>8.2f} {m['mse']:>11.4g} {m['rmse']:>11.4g}   "
            f"[{lo:.4g}, {hi:.4g}]"
        )
    return 0


def _simulate(args: argparse.Namespace) -> int:
    import torch

    from .datasets import load_table
    from .experiment import write_text_atomic
    from .model import SimulationDivergedError

    _refuse_overwrite([args.out], args.force)
    model = _load_model(args.model, _check_device(args.device))
    table = load_table(args.data, key=args.key)
    u, y, input_names, output_name = _select(
        table, args.inputs, args.output, n_inputs=model.n_inputs, output_optional=True
    )
    n = u.shape[0]
    warmup = _warmup(args, model, n, model.max_lag if y is not None else 0, allow_rest=True)
    if warmup and y is None:
        raise CLIError(
            f"--warmup {warmup} needs the measured output in the file; it has only "
            "the inputs (use --warmup 0 to start at rest, or name it with --output)"
        )
    like = {"dtype": model.dtype, "device": model.device}
    u_t = u[None].to(**like)
    try:
        with torch.no_grad():
            if warmup:
                y_t = y[None, :, None].to(**like)
                y_sim = model.simulate(u_t[:, warmup:], y_t[:, :warmup], u_t[:, :warmup])
            else:
                y_sim = model.simulate(u_t)
    except SimulationDivergedError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 1
    sim = [math.nan] * warmup + y_sim[0, :, 0].cpu().tolist()
    y_name = output_name or "y"
    header = ["k", *input_names, *([y_name] if y is not None else []), f"{y_name}_sim"]
    rows = [",".join(header)]
    u_rows = u.tolist()
    y_rows = y.tolist() if y is not None else None
    for k in range(n):
        cells = [str(k), *(repr(v) for v in u_rows[k])]
        if y_rows is not None:
            cells.append(repr(y_rows[k]))
        cells.append("NaN" if math.isnan(sim[k]) else repr(sim[k]))
        rows.append(",".join(cells))
    write_text_atomic(args.out, "\n".join(rows) + "\n")
    start = "at rest" if not warmup else f"after a {warmup}-sample measured warm-up"
    print(f"torchfuzzy simulate: {n - warmup} free-run samples {start} written to {args.out}")
    return 0


# -- the parser ------------------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    """argparse whose errors are one line, ``torchfuzzy: error: …``, exit status 2."""

    def error(self, message: str) -> NoReturn:
        command = self.prog.removeprefix(PROG).strip()
        where = f"{command}: " if command else ""
        self.exit(EXIT_USAGE, f"{PROG}: error: {where}{message} (see '{self.prog} --help')\n")


class _Formatter(argparse.HelpFormatter):
    """Appends ``(default: …)`` to options that have a meaningful default."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if (
            action.option_strings
            and action.default is not None
            and action.default is not False
            and action.default != argparse.SUPPRESS
            and "default" not in text
        ):
            text += " (default: %(default)s)"
        return text


def build_parser(*, fit_settings: bool = True) -> argparse.ArgumentParser:
    """The argument parser of every command (``torchfuzzy COMMAND --help`` lists the options).

    Args:
        fit_settings: add ``fit``'s identification flags, generated from
            :mod:`torchfuzzy.identification.settings`, which imports torch; :func:`main` leaves
            them out unless the command is ``fit``, so that ``torchfuzzy --help`` answers fast.
    """
    from . import __version__

    parser = _Parser(
        prog=PROG,
        description="Identify fractional-order systems with a Takagi–Sugeno fuzzy multi-model.",
    )
    parser.add_argument("--version", action="version", version=f"torchfuzzy {__version__}")
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=_Parser
    )
    defaults = _Formatter

    demo = sub.add_parser(
        "demo",
        help="the paper's academic example end to end",
        description="Run the paper's academic example (section 4.1) on data "
        "the package generates itself.",
    )
    demo.add_argument(
        "--out", type=Path, default=Path("runs/demo"), help="output directory (default: runs/demo)"
    )
    demo.add_argument("--seed", type=int, default=1, help="seed of the data generator (default: 1)")
    demo.add_argument("--tensorboard", action="store_true", help="log the fit to OUT/tensorboard")
    demo.add_argument("--quick", action="store_true", help="tiny iteration counts (smoke test)")
    demo.set_defaults(func=_demo)

    fit = sub.add_parser(
        "fit",
        formatter_class=defaults,
        help="fit a model to a recording (text/CSV, .npz, .mat)",
        description="Fit a fractional TS fuzzy model to DATA: the first part trains, the rest "
        "tests (split in time). Writes OUT/model.pt, metrics.json, history.json, rules.md, "
        "rules.csv and the PNG figures, then prints a summary.",
    )
    fit.add_argument(
        "data",
        type=Path,
        metavar="DATA",
        help="data file: text/CSV (optional header), .npz or .mat",
    )
    fit.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    _add_columns(fit)
    if fit_settings:
        _add_settings(fit)
    fit.add_argument(
        "--train-fraction",
        type=_fraction,
        default=0.5,
        metavar="F",
        help="fraction of the samples, from the start, that trains",
    )
    fit.add_argument(
        "--device",
        default="cpu",
        metavar="cpu|cuda",
        help="where to fit (the model is saved there)",
    )
    fit.add_argument("--tensorboard", action="store_true", help="log the fit to DIR/tensorboard")
    fit.add_argument(
        "--no-baselines",
        action="store_true",
        help="skip the integer-order ARX and one-rule fractional ARX baselines",
    )
    fit.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    fit.add_argument(
        "--force", action="store_true", help="overwrite the results of an earlier fit in DIR"
    )
    fit.set_defaults(func=_fit)

    ev = sub.add_parser(
        "evaluate",
        formatter_class=defaults,
        help="metrics of a saved model on new data",
        description="One-step prediction and free-run metrics (MSE, RMSE, fit %, error range) "
        "of MODEL on the whole of DATA. The first WARMUP samples are measured history: the "
        "free run starts after them, and both modes are scored on the same samples k >= WARMUP.",
    )
    _add_saved_model_io(
        ev, "measured warm-up samples, at least the model's max_lag (default: max_lag)"
    )
    ev.add_argument("--json", action="store_true", help="print the metrics as JSON")
    ev.set_defaults(func=_evaluate)

    sim = sub.add_parser(
        "simulate",
        formatter_class=defaults,
        help="write a saved model's free-run output as CSV",
        description="Free-run simulation of MODEL on the inputs of DATA, written to FILE as CSV "
        "with columns k, the inputs, the measured output (if DATA has one) and <output>_sim "
        "(NaN during the warm-up). A file with only the model's input columns starts at rest.",
    )
    _add_saved_model_io(
        sim,
        "measured warm-up samples: 0 starts at rest, otherwise at least max_lag (default: "
        "max_lag with a measured output, else 0)",
    )
    sim.add_argument("--out", type=Path, required=True, metavar="FILE", help="the CSV to write")
    sim.add_argument("--force", action="store_true", help="overwrite FILE")
    sim.set_defaults(func=_simulate)
    return parser


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text or type(err).__name__


def _command(argv: Sequence[str]) -> str | None:
    """The command word: the first argument that is not an option (the top level has none
    that take a value)."""
    return next((a for a in argv if not a.startswith("-")), None)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (2 for usage and data errors)."""
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(fit_settings=_command(argv) == "fit")
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (CLIError, ValueError, OSError, ImportError) as err:
        print(f"{PROG}: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(
            f"{PROG}: interrupted; files already written are complete, the others were not written",
            file=sys.stderr,
        )
        return 130


if __name__ == "__main__":
    sys.exit(main())
