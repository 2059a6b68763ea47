"""The ``torchfuzzy`` command line: ``demo``, ``fit``, ``evaluate`` and ``simulate``.

- ``demo`` runs the paper's academic example on data the package generates.
- ``fit DATA --out DIR`` fits a model to a user's recording (first part trains, the rest tests)
  and writes what :func:`torchfuzzy.run_experiment` writes; ``fit DATA1 DATA2 … [--validate
  FILE] [--test FILE]`` fits on several whole recordings, each its own experiment
  (:func:`torchfuzzy.experiment.run_recordings`), scoring each and all of them pooled.
- ``evaluate MODEL DATA`` reports one-step and free-run metrics of a saved model on a new file.
- ``simulate MODEL DATA --out FILE`` writes the free-run output as CSV.

Data files are whatever :func:`torchfuzzy.load_table` reads (text/CSV with or without a header,
``.npz``, ``.mat``); columns are chosen by index or header name (variables of a ``.mat``/``.npz``
workspace by name). A leading, strictly increasing column named like ``time``/``t``/``timestamp``
is the time axis, not an input. ``fit`` saves the column names in the model, and ``evaluate`` and
``simulate`` read new files by them. Bad arguments, unreadable files, bad columns and a free run
that diverges in ``simulate`` end with one line ``torchfuzzy: error: …`` on stderr and exit
status 2; warnings are one line ``torchfuzzy: warning: …``. Results are never replaced without
``--force``. ``fit`` and ``demo`` stage their folder beside ``--out`` and swap it in whole at the
end (one writer at a time); other files go through a temporary file and a rename. SIGTERM ends
like Ctrl-C (one line, temporary files removed), with exit status 143.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shlex
import signal
import sys
import threading
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple, NoReturn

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


def _divergence_factor(text: str) -> float | None:
    if text.lower() == "none":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number or 'none', got {text!r}")
    return value


# -- shared helpers --------------------------------------------------------------------------
def _warn(text: str) -> None:
    print(f"{PROG}: warning: {text}", file=sys.stderr)


class _OneLineWarnings:
    """``warnings.showwarning`` while a command runs: one line, not a Python source line, and
    each text once (a fit can raise the same one at every least-squares solve); :meth:`close`
    says how many repeats it left out."""

    def __init__(self) -> None:
        self.seen: set[str] = set()
        self.repeats = 0

    def __call__(self, message: Warning | str, *_: object, **__: object) -> None:
        text = _one_line(message)
        if text in self.seen:
            self.repeats += 1
            return
        self.seen.add(text)
        _warn(text)

    def close(self) -> None:
        if self.repeats:
            _warn(f"{self.repeats} repeat(s) of the warning(s) above left out")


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


class _Selection(NamedTuple):
    """The columns a command uses: ``u`` ``(time, n_inputs)`` and ``y`` ``(time,)`` (``None``:
    no measured output) as float64, their names, and the time axis (``None``: none)."""

    u: Any
    y: Any
    inputs: list[str]
    output: str | None
    time: dict[str, Any] | None
    t: Any

    def describe(self) -> str:
        output = "no measured output" if self.output is None else f"output {self.output!r}"
        text = f"inputs {self.inputs}, {output}"
        if self.time is not None:
            step = self.time["sampling_time"]
            spacing = "uneven steps" if step is None else f"step {step:g}"
            text += f", time axis {self.time['name']!r} ({spacing})"
        return text


def _named(table: Any) -> bool:
    """Whether every column of the table has a name (a header, or an archive's variables)."""
    return bool(table.columns) and len(table.columns) == table.data.shape[1]


def _time_index(
    table: Any, in_idx: list[int] | None, out_idx: int | None, recorded: str | None = None
) -> int | None:
    """The table's time axis, unless the user chose that column as a signal (``in_idx``
    ``None``: the inputs are to be every other column): a leading time column, or else the
    column of the name a model recorded as its time axis (``recorded``) wherever it stands,
    if it strictly increases."""
    from .datasets import is_time_name

    chosen = [*(in_idx or []), *([] if out_idx is None else [out_idx])]
    index = table.time_column(recorded)
    if index is None and in_idx is None and _named(table) and is_time_name(table.columns[0]):
        _warn(
            f"{table.path}: column {table.columns[0]!r} is named like a time axis but does not "
            "strictly increase, so it is read as a signal; choose the columns with --inputs"
        )
    return None if index in chosen else index


def _time_info(table: Any, index: int) -> dict[str, Any]:
    t = table.data[:, index]
    steps = t.diff()
    step = float(t[-1] - t[0]) / (t.shape[0] - 1)
    even = float(steps.max() - steps.min()) <= 0.01 * step
    if not even:
        _warn(
            f"{table.path}: the time column {table.columns[index]!r} is not evenly spaced "
            f"(steps from {float(steps.min()):g} to {float(steps.max()):g}); the model treats "
            "the samples as equally spaced"
        )
    return {
        "name": table.columns[index],
        "start": float(t[0]),
        "end": float(t[-1]),
        "sampling_time": step if even else None,
    }


def _free(table: Any, *taken: int | None) -> list[int]:
    return [i for i in range(table.data.shape[1]) if i not in taken]


def _last_free(table: Any, in_idx: list[int] | None, time_idx: int | None) -> int:
    """The default output: the last column that is neither an input nor the time axis."""
    free = [i for i in _free(table, time_idx) if i not in (in_idx or [])]
    if not free:
        raise CLIError(f"{table.path}: every column is an input; name the output with --output")
    return free[-1]


def _selection(
    table: Any,
    in_idx: list[int],
    out_idx: int | None,
    time_idx: int | None,
    *,
    n_inputs: int | None = None,
) -> _Selection:
    """Check the chosen columns (against a saved model's ``n_inputs``) and take them out."""
    import torch

    n_cols = table.data.shape[1]
    if len(set(in_idx)) != len(in_idx):
        raise CLIError(f"--inputs names a column twice: {in_idx}")
    if out_idx is not None and out_idx in in_idx:
        raise CLIError(
            f"column {out_idx} is both an input and the output; change --inputs or --output"
        )
    if not in_idx:
        raise CLIError(
            f"{table.path}: needs at least one input column besides the output and the time "
            f"axis (it has {n_cols} column(s))"
        )
    if n_inputs is not None and len(in_idx) != n_inputs:
        raise CLIError(
            f"the model has {n_inputs} input(s) but {len(in_idx)} input column(s) were "
            f"selected from {table.path} (columns {in_idx}); choose them with --inputs "
            "(and the measured output with --output)"
        )

    def name(i: int, default: str) -> str:
        return table.columns[i] if _named(table) else default

    return _Selection(
        u=table.data[:, in_idx].to(torch.float64),
        y=None if out_idx is None else table.data[:, out_idx],
        inputs=[name(i, "u" if len(in_idx) == 1 else f"u{j + 1}") for j, i in enumerate(in_idx)],
        output=None if out_idx is None else name(out_idx, "y"),
        time=None if time_idx is None else _time_info(table, time_idx),
        t=None if time_idx is None else table.data[:, time_idx],
    )


def _select_for_fit(table: Any, inputs: list[str] | None, output: str | None) -> _Selection:
    """``--inputs``/``--output``; by default the output is the last column that is neither an
    input nor the time axis, and the inputs are the other columns but the time axis."""
    in_idx = None if inputs is None else [table.index(c) for c in inputs]
    out_idx = None if output is None else table.index(output)
    time_idx = _time_index(table, in_idx, out_idx)
    if out_idx is None:
        out_idx = _last_free(table, in_idx, time_idx)
    if in_idx is None:
        in_idx = _free(table, out_idx, time_idx)
    return _selection(table, in_idx, out_idx, time_idx)


def _select_for_model(
    table: Any, args: argparse.Namespace, model: Any, *, need_output: bool
) -> _Selection:
    """The columns of a saved model's new data: ``--inputs``/``--output``, else the names the
    model recorded when it was fitted. A file whose columns cannot be told apart by name (no
    header, or a model saved before models recorded names) is read by position only where that
    cannot mistake the output for an input."""
    recorded = model.signals or {}
    named = _named(table)
    rec_in = recorded.get("inputs") if named else None
    rec_out = recorded.get("output") if named else None
    columns = f"its columns: {', '.join(table.columns)}"

    in_idx = None if args.inputs is None else [table.index(c) for c in args.inputs]
    if in_idx is None and rec_in:
        missing = [c for c in rec_in if c not in table.columns]
        if missing:
            raise CLIError(
                f"{table.path} has no column {missing[0]!r}, an input the model was fitted on "
                f"({columns}); name the input column(s) with --inputs"
            )
        in_idx = [table.columns.index(c) for c in rec_in]
    if args.output is not None:
        out_idx: int | None = table.index(args.output)
    elif rec_out in table.columns:
        out_idx = table.columns.index(rec_out)
    elif need_output and rec_out:
        raise CLIError(
            f"{table.path} has no column {rec_out!r}, the output the model was fitted on "
            f"({columns}); name the measured output with --output"
        )
    else:
        out_idx = None  # simulate: only a named or recorded output is the measured one
    time_idx = _time_index(table, in_idx, out_idx, recorded.get("time") if named else None)
    if out_idx is None and need_output:
        out_idx = _last_free(table, in_idx, time_idx)
    if in_idx is None:
        if not need_output and model.n_inputs > 1:
            why = (
                "the model records no column names (it was saved before torchfuzzy recorded them)"
                if named
                else "the file has no header of column names"
            )
            raise CLIError(
                f"{table.path}: cannot tell which columns are the model's {model.n_inputs} "
                f"inputs and which is a measured output ({why}); name the inputs with --inputs"
            )
        in_idx = _free(table, out_idx, time_idx)
    selection = _selection(table, in_idx, out_idx, time_idx, n_inputs=model.n_inputs)
    _compare_sampling(selection, recorded, table.path)
    return selection


def _compare_sampling(selection: _Selection, recorded: dict[str, Any], path: str) -> None:
    fitted = recorded.get("sampling_time")
    now = None if selection.time is None else selection.time["sampling_time"]
    if fitted and now and abs(now - fitted) > 0.01 * fitted:
        _warn(
            f"{path} is sampled every {now:g} but the model was fitted on samples {fitted:g} "
            "apart; resample the data to the model's step"
        )


def _signals(selection: _Selection, table: Any) -> dict[str, Any]:
    """What ``fit`` records in the model: names only where the file had them."""
    from .datasets import column_unit

    named = _named(table)
    time = selection.time
    columns = [*selection.inputs, selection.output, None if time is None else time["name"]]
    units = {c: column_unit(c) for c in columns if named and c is not None}
    return {
        "inputs": selection.inputs if named else None,
        "output": selection.output if named else None,
        "time": None if time is None else time["name"],
        "sampling_time": None if time is None else time["sampling_time"],
        "units": {c: u for c, u in units.items() if u is not None},
    }


def _load_data(args: argparse.Namespace, model: Any = None, path: Path | None = None) -> Any:
    """The table of ``path`` (default ``args.data``); the named columns pick the signals of a
    workspace archive."""
    from .datasets import load_table

    recorded = (model.signals or {}) if model is not None else {}
    names = [*(args.inputs or []), args.output, *(recorded.get("inputs") or []),
             recorded.get("output")]
    path = args.data if path is None else path
    return load_table(path, key=args.key, signals=[c for c in names if c is not None])


def _select_like(table: Any, first: _Selection, first_table: Any, args: argparse.Namespace,
                 role: str) -> _Selection:
    """Another recording of a fit: the first training file's columns, by name where both
    files have headers, else by position (then the files must have as many columns)."""
    if _named(first_table) and _named(table):
        if sorted(table.columns) != sorted(first_table.columns):
            raise CLIError(
                f"{role} file {table.path} has the columns {', '.join(table.columns)} but "
                f"{first_table.path} has {', '.join(first_table.columns)}: every recording of "
                "a fit needs the same columns"
            )
        return _select_for_fit(table, first.inputs, first.output)
    if table.data.shape[1] != first_table.data.shape[1]:
        raise CLIError(
            f"{role} file {table.path} has {table.data.shape[1]} column(s) but {first_table.path} "
            f"has {first_table.data.shape[1]}: every recording of a fit needs the same columns"
        )
    return _select_for_fit(table, args.inputs, args.output)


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


def _add_columns(p: argparse.ArgumentParser, *, saved_model: bool = False) -> None:
    recorded = "the names the model was fitted on, else " if saved_model else ""
    p.add_argument(
        "--inputs",
        type=_columns,
        metavar="COLS",
        help="input columns, a comma list of indices (from 0), header names or a workspace's "
        f"variables (default: {recorded}every column but the output and the time axis)",
    )
    output = (
        "the model's output name if the file has it; evaluate: else the last column that is "
        "neither an input nor the time axis"
        if saved_model
        else "the last column that is neither an input nor the time axis"
    )
    p.add_argument(
        "--output",
        metavar="COL",
        help=f"output column, an index, a header name or a variable (default: {output})",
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
        text = text.replace("%", "%%")  # argparse %-formats help strings
        target = groups[group]
        if isinstance(kind, Flag) and not kind.auto:
            target.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=default, help=text
            )
        elif isinstance(kind, Flag):  # --bias [auto|yes|no], and --no-bias as for any flag
            target.add_argument(
                flag, nargs="?", const=True, type=kind.parse, default=default,
                metavar=kind.metavar, help=f"{text} (bare: yes)",
            )
            target.add_argument(
                "--no-" + flag[2:], dest=name, action="store_const", const=False,
                help=f"same as {flag} no",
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
    _add_columns(p, saved_model=True)
    p.add_argument("--warmup", type=_nonneg_int, metavar="N", help=warmup_help)
    p.add_argument("--device", default="cpu", metavar="cpu|cuda", help="where to run the model")


# -- commands --------------------------------------------------------------------------------
def _alpha_text(result: dict, note: str = "") -> str:
    """α̂ with its standard error on the training data where the fit gave one, and ``note``
    in the same parentheses."""
    spread = result.get("alpha_uncertainty") or {}
    se = spread.get("se")
    orders = result.get("orders")  # separate orders: α_y, then one per input
    if orders:
        ses = spread.get("orders_se") or [None] * len(orders)
        names = ["α̂_y"] + [f"α̂_u{j}" if len(orders) > 2 else "α̂_u"
                            for j in range(1, len(orders))]
        text = ", ".join(f"{n} = {a:.4f}" + ("" if e is None else f" ± {e:.4f}")
                         for n, a, e in zip(names, orders, ses))
        se = next((e for e in ses if e is not None), None)
    else:
        text = f"α̂ = {result['alpha']:.4f}" + ("" if se is None else f" ± {se:.4f}")
    notes = ([] if se is None else ["standard error"]) + ([note] if note else [])
    return text + (f" ({'; '.join(notes)})" if notes else "")


def _tensorboard_hint(out: Path) -> None:
    print(f"TensorBoard: tensorboard --logdir {shlex.quote(str(out / 'tensorboard'))}")


def _demo(args: argparse.Namespace) -> int:
    from .experiment import format_summary, run_academic

    started = time.perf_counter()
    print(
        "torchfuzzy demo: the paper's academic example (section 4.1), 1000 generated samples, "
        "the first 500 train, the last 500 test"
    )
    result = run_academic(
        args.out,
        seed=args.seed,
        tensorboard=args.tensorboard,
        quick=args.quick,
        overwrite=args.force,
    )
    print(format_summary(result))
    print(
        f"{_alpha_text(result, 'true 0.6')}, {result['n_rules']} rules, fit in "
        f"{result['fit_seconds']:.2f} s ({time.perf_counter() - started:.1f} s in all, with "
        f"the baselines and figures); results in {args.out}/"
    )
    print(
        "note: with the paper's regressor the one-step cost falls as α → 0 (the system's "
        "Δ^α[u²] terms are not in its span; see alpha_profile in metrics.json and the README's "
        "Results); 'python scripts/academic_example.py --square-input' adds u² as an input "
        "and recovers α"
    )
    if args.tensorboard:
        _tensorboard_hint(args.out)
    return 0


def _check_excitation(selection: _Selection, n_train: int) -> None:
    """Refuse a signal with no variation on the training part: nothing can be identified from
    it (the fit would end in a table of -inf or every structure diverging)."""
    if n_train < 2:
        return  # run_experiment says what is wrong with so short a training part
    signals = [(selection.output, selection.y), *zip(selection.inputs, selection.u.T)]
    for j, (name, values) in enumerate(signals):
        part = values[:n_train]
        if bool((part == part[0]).all()):
            what = "output" if j == 0 else "input"
            raise CLIError(
                f"the {what} column {name!r} is constant ({float(part[0]):g}) on the training "
                f"part (the first {n_train} samples): a model cannot be identified from it; "
                f"check that it is the right column (--inputs/--output) and that the recording "
                "holds a response"
            )


def _fit(args: argparse.Namespace) -> int:
    from .experiment import format_summary, run_experiment

    started = time.perf_counter()
    out: Path = args.out
    device = _check_device(args.device)
    if _join_torchrun(args, device):
        try:
            return _fit_recordings(args, device, started)
        finally:
            import torch.distributed as dist

            dist.destroy_process_group()
    if len(args.data) > 1 or args.test is not None or args.validate is not None:
        return _fit_recordings(args, device, started)
    args.data = args.data[0]
    table = _load_data(args)
    sel = _select_for_fit(table, args.inputs, args.output)
    _check_excitation(sel, round(sel.u.shape[0] * args.train_fraction))
    settings: dict[str, Any] = {name: getattr(args, name) for name in _setting_names()}
    settings["device"] = device
    print(
        f"torchfuzzy fit: {args.data} ({sel.u.shape[0]} samples), {sel.describe()}; the first "
        f"{args.train_fraction:g} trains, the rest tests"
    )
    result = run_experiment(
        sel.u,
        sel.y,
        out,
        name=Path(args.data).stem,
        train_fraction=args.train_fraction,
        settings=settings,
        baselines=not args.no_baselines,
        tensorboard=args.tensorboard,
        input_names=sel.inputs,
        output_name=sel.output,
        plots=not args.no_plots,
        overwrite=args.force,
        signal_names=_signals(sel, table),
        extra={
            "data": {
                "path": str(args.data),
                "inputs": sel.inputs,
                "output": sel.output,
                "time": sel.time,
                "n_samples": int(sel.u.shape[0]),
            }
        },
    )
    print(format_summary(result))
    st = result["structure"]
    # what the total holds: only what this run did
    parts = [p for p, on in (("the baselines", not args.no_baselines),
                             ("figures", not args.no_plots)) if on]
    extras = f", with {' and '.join(parts)}" if parts else ""
    search = st.get("search") or {}  # None for a fixed structure
    kept_basis = search.get("input_features")
    if kept_basis == "partition":
        kept_basis += f" of {search.get('feature_sets')} sets"
    features = "" if kept_basis in (None, "none") else f", input features {kept_basis}"
    if st.get("output_products"):
        features += ", output products"
    if st.get("input_products"):
        features += ", input products"
    print(
        f"structure na={st['na']} nb={st['nb']} nk={st['nk']}{features}, operating point "
        f"u0={[round(v, 6) for v in st['operating_point']['u0']]} "
        f"y0={st['operating_point']['y0']:.6g}; {_alpha_text(result)}, "
        f"{result['n_rules']} rules, fit in {result['fit_seconds']:.2f} s "
        f"({time.perf_counter() - started:.1f} s in all{extras}); "
        f"results in {out}/"
    )
    compared = search.get("offset_rmse") or {}
    if search.get("offset") == "none" and compared.get("mean") is not None:
        # The units' zero won the held-out comparison: say that this model, unlike one around
        # the training means, would differ in other units (°C or K), and how to avoid it.
        print(
            f"note: --offset auto kept the units' zero as the operating point (held-out free-run "
            f"RMSE {compared['none']:.4g} against {compared['mean']:.4g} around the training "
            "means), so this model depends on where the units put zero (°C and K give different "
            "models); --offset mean fits one model whatever the units"
        )
    bases = search.get("features_with_rules")
    if bases and bases["kept"] == "none":
        plain, basis = bases["tried"][:2]  # then the coarser partitions, where any were tried
        print(
            f"note: --input-features auto: the {basis['features']} basis won the structure "
            "search of the one-rule model, but the rule base without it fits the held-out free "
            f"run better ({plain['n_rules']} rules, held-out score {_score(plain)}, against "
            f"{basis['n_rules']} rules and {_score(basis)} with it); --input-features "
            f"{basis['features']} keeps it"
        )
    partitions = search.get("partition_sets")
    if search.get("input_features") == "partition" and partitions:
        first = partitions[0]
        kept = next((p for p in partitions if p["sets"] == search.get("feature_sets")), first)
        if kept["sets"] != first["sets"]:
            print(
                f"note: --feature-sets auto: the partition kept {kept['sets']} sets (held-out "
                f"free-run RMSE {kept['rmse']:.4g} against {first['rmse']:.4g} with "
                f"{first['sets']}); --feature-sets N fixes the count"
            )
    again = search.get("orders_at_sets")
    if again and again["kept"] and (st["na"], list(st["nb"])) == (
        again["searched"]["na"], again["searched"]["nb"]
    ):
        found, new = again["found"], again["searched"]
        print(
            f"note: the orders were searched again with the {again['sets']}-set partition: "
            f"na={new['na']} nb={new['nb']} (held-out free-run RMSE {new['rmse']:.4g} against "
            f"{found['rmse']:.4g} at na={found['na']} nb={found['nb']}, the orders found with "
            "fewer sets)"
        )
    constant = search.get("constant_with_rules")
    if constant and constant["kept"] != constant["tried"][0]["bias"]:
        first, kept = constant["tried"][0], constant["tried"][-1]
        print(
            f"note: the rule base fits the held-out free run better "
            f"{'with' if kept['bias'] else 'without'} a constant term per rule "
            f"({kept['n_rules']} rules, held-out score {_score(kept)}, against "
            f"{first['n_rules']} rules and {_score(first)} as the structure search chose); "
            "--bias yes/no fixes it"
        )
    orders = search.get("orders_with_rules")
    if orders:
        linear = orders["tried"][0]
        kept = next(t for t in orders["tried"] if {k: t[k] for k in orders["kept"]} ==
                    orders["kept"])
        if kept is not linear:  # the rules replaced the linear search's orders: say on what
            print(
                f"note: the rule base fits the held-out free run better with fewer lags: "
                f"na={kept['na']} nb={kept['nb']} ({kept['n_rules']} rules, held-out score "
                f"{_score(kept)}) replaced the linear search's na={linear['na']} "
                f"nb={linear['nb']} ({linear['n_rules']} rules, {_score(linear)}); "
                "--na/--nb fix the orders"
            )
    if result["test"]["simulation"].get("diverged"):
        _warn(
            f"the model's free run diverges on the test part (step "
            f"{result['test']['simulation']['diverged_at_step']}); do not use it as a plant model"
        )
    if args.tensorboard:
        _tensorboard_hint(out)
    return 0


def _score(tried: dict) -> str:
    """A compared rule base's held-out score as the notes print it (``None``: it diverged)."""
    return "diverged" if tried["score"] is None else f"{tried['score']:.4g}"


def _join_torchrun(args: argparse.Namespace, device: str) -> bool:
    """Under ``torchrun`` with several processes: join its group (gloo on the CPU, NCCL on
    CUDA) and keep only this process's block of the DATA files, in order. False otherwise."""
    if int(os.environ.get("WORLD_SIZE", "1")) < 2:
        return False
    import datetime

    import torch.distributed as dist

    from .distributed import shard_bounds

    if not dist.is_initialized():
        backend = "nccl" if device.startswith("cuda") else "gloo"
        if backend == "nccl":
            import torch

            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
        dist.init_process_group(backend, timeout=datetime.timedelta(seconds=args.dist_timeout))
    world, rank = dist.get_world_size(), dist.get_rank()
    start, stop = shard_bounds(len(args.data), world, rank)
    args.all_data, args.data = list(args.data), list(args.data)[start:stop]
    if rank != 0:  # rank 0 alone scores validation and test and writes
        args.validate = args.test = None
        args.tensorboard = False
    return True


def _fit_recordings(args: argparse.Namespace, device: str, started: float) -> int:
    """``fit`` on several whole recordings (each its own experiment), with an optional
    validation and test recording: nothing is split by ``--train-fraction``. Under torchrun
    this process has its block of the files (``args.all_data`` holds them all)."""
    from .experiment import format_summary, run_recordings

    tables = [_load_data(args, path=p) for p in args.data]
    sel = _select_for_fit(tables[0], args.inputs, args.output)
    train = [sel] + [_select_like(t, sel, tables[0], args, "training") for t in tables[1:]]
    _check_same_columns(args, sel)
    for s_ in train:
        _check_excitation(s_, s_.u.shape[0])
    extra_sel = {}
    for role, path in (("validation", args.validate), ("test", args.test)):
        if path is not None:
            extra_sel[role] = _select_like(_load_data(args, path=path), sel, tables[0], args, role)
    settings: dict[str, Any] = {name: getattr(args, name) for name in _setting_names()}
    settings["device"] = device
    # Under torchrun each process says which block of the files it holds.
    tag = f" [process {os.environ['RANK']}]" if hasattr(args, "all_data") else ""
    print(
        f"torchfuzzy fit{tag}: {len(train)} training recording(s) "
        f"({', '.join(f'{p} ({s_.u.shape[0]} samples)' for p, s_ in zip(args.data, train))}), "
        f"{sel.describe()}"
        + "".join(f"; {role} {getattr(args, 'validate' if role == 'validation' else role)}"
                  for role in extra_sel)
    )

    def pair(s_: _Selection) -> tuple[Any, Any]:
        return s_.u, s_.y

    def describe(path: Path, s_: _Selection) -> dict[str, Any]:
        return {"path": str(path), "n_samples": int(s_.u.shape[0])}

    files = {"train": _gathered([describe(p, s_) for p, s_ in zip(args.data, train)])}
    for role, s_ in extra_sel.items():
        files[role] = describe(args.validate if role == "validation" else args.test, s_)
    try:
        result = run_recordings(
            [pair(s_) for s_ in train],
            args.out,
            name=Path(args.data[0]).stem,
            names=[str(p) for p in args.data],
            validation=pair(extra_sel["validation"]) if "validation" in extra_sel else None,
            test=pair(extra_sel["test"]) if "test" in extra_sel else None,
            validation_name=str(args.validate),
            test_name=str(args.test),
            settings=settings,
            tensorboard=args.tensorboard,
            plots=not args.no_plots,
            overwrite=args.force,
            signal_names=_signals(sel, tables[0]),
            extra={"data": {"inputs": sel.inputs, "output": sel.output, "time": sel.time,
                            "files": files}},
        )
    except ValueError as err:  # name the file, not only the recording's index
        raise CLIError(_name_files(str(err), getattr(args, "all_data", args.data))) from None
    if result is None:  # another rank of a torchrun fit: rank 0 reports and writes
        return 0
    print(format_summary(result))
    for part in ("train", "validation", "test"):
        for rec in result["recordings"][part]:
            fit = rec["simulation"].get("fit")
            shown = "diverged" if rec["simulation"].get("diverged") else _number(fit, ".2f")
            print(f"{part:<10} {rec['name']}: free-run fit {shown} %")
    print(
        f"{_alpha_text(result)}, {result['n_rules']} rules, fit in "
        f"{result['fit_seconds']:.2f} s ({time.perf_counter() - started:.1f} s in all); "
        f"results in {args.out}/"
    )
    if args.tensorboard:
        _tensorboard_hint(args.out)
    return 0


def _gathered(items: list[Any]) -> list[Any]:
    """Every torchrun process's ``items``, in rank order (``items`` without torchrun)."""
    from .distributed import gather_list, group_of, sharded

    with sharded(group_of(None)):
        return gather_list(items)


def _check_same_columns(args: argparse.Namespace, sel: _Selection) -> None:
    """Under torchrun, every process's files must have the columns of rank 0's first file."""
    if not hasattr(args, "all_data"):
        return
    mine = (list(sel.inputs), sel.output, str(args.data[0]))
    for inputs, output, path in _gathered([mine]):
        if (inputs, output) != (mine[0], mine[1]):
            raise CLIError(
                f"{path} has input(s) {inputs} and output {output!r}, but {mine[2]} has "
                f"{mine[0]} and {mine[1]!r}: every training file must have the same columns"
            )


def _name_files(message: str, paths: Sequence[Path]) -> str:
    """identify counts recordings from 0: say which file that is."""
    return re.sub(
        r"(?<!validation )recording (\d+)",
        lambda m: f"recording {m.group(1)} ({paths[int(m.group(1))]})"
        if int(m.group(1)) < len(paths) else m.group(0),
        message,
    )


def _metrics(model: Any, u: Any, y: Any, warmup: int) -> dict[str, Any]:
    import torch

    from .experiment import _simulate_report
    from .metrics import report

    k0 = model.max_lag
    start = max(warmup, k0)  # a one-step prediction needs max_lag measured samples before it
    with torch.no_grad():
        y_pred = model(u, y)[:, start - k0 :]
        pred = report(y[:, start:], y_pred)
        history = (u[:, :warmup], y[:, :warmup]) if warmup else (None, None)
        sim, _ = _simulate_report(model, u[:, warmup:], y[:, warmup:], *history)
    return {"prediction": pred, "simulation": sim}


def _number(value: float | None, spec: str) -> str:
    """A metric, or ``n/a`` where it is beyond float64 (its ``reason`` says why)."""
    return "n/a" if value is None else format(value, spec)


def _evaluate(args: argparse.Namespace) -> int:
    from ._io import finite_json

    model = _load_model(args.model, _check_device(args.device))
    sel = _select_for_model(_load_data(args, model), args, model, need_output=True)
    n = sel.u.shape[0]
    warmup = _warmup(args, model, n, model.max_lag, allow_rest=True)
    like = {"dtype": model.dtype, "device": model.device}
    u_t, y_t = sel.u[None].to(**like), sel.y[None, :, None].to(**like)
    result = {
        "model": str(args.model),
        "data": str(args.data),
        "inputs": sel.inputs,
        "output": sel.output,
        "time": sel.time,
        "n_samples": n,
        "warmup": warmup,
        "n_evaluated": n - warmup,
        "n_predicted": n - max(warmup, model.max_lag),
        "alpha": model.output_alpha.item(),
        **({"orders": model.alpha.tolist()} if model.separate_orders else {}),
        "n_rules": int(model.n_rules),
        "max_lag": model.max_lag,
        **_metrics(model, u_t, y_t, warmup),
    }
    if args.json:
        print(json.dumps(finite_json(result), indent=2, allow_nan=False))
        return 0
    print(
        f"torchfuzzy evaluate: {args.model} on {args.data} ({sel.describe()}); "
        + (f"{n} samples, the first {warmup} are warm-up, metrics on the last {n - warmup}"
           if warmup else f"{n} samples, the free run from rest on all of them, the one-step "
           f"prediction on the last {n - model.max_lag}")
    )
    print(f"α̂ = {result['alpha']:.4f}, {result['n_rules']} rules")
    print(f"{'mode':<12} {'fit %':>8} {'MSE':>11} {'RMSE':>11}   error range")
    for mode in ("prediction", "simulation"):
        m = result[mode]
        if m.get("diverged"):
            print(f"{mode:<12} diverged at step {m['diverged_at_step']} after the warm-up")
            continue
        span = "n/a" if m["error_range"] is None else "[{:.4g}, {:.4g}]".format(*m["error_range"])
        print(
            f"{mode:<12} {_number(m['fit'], '.2f'):>8} {_number(m['mse'], '.4g'):>11} "
            f"{_number(m['rmse'], '.4g'):>11}   {span}"
        )
        if m.get("reason"):
            print(f"{'':<12} ({m['reason']})")
    return 0


def _diverged(err: Any, factor: float | None) -> CLIError:
    unstable = "so the model is unstable on this input (is it inside the training range?)"
    if factor is None:
        return CLIError(
            f"the free run diverged at its step {err.step}: ŷ = {err.value:.6g} with no bound "
            f"set (--divergence-factor none), {unstable}"
        )
    return CLIError(
        f"the free run diverged at its step {err.step}: ŷ = {err.value:.6g} is beyond "
        f"{factor:g} times the half-width of the training output range, {unstable}; to let it "
        "run on, raise --divergence-factor, or give --divergence-factor none to stop only at "
        "non-finite values"
    )


def _simulate(args: argparse.Namespace) -> int:
    import torch

    from .experiment import write_text_atomic
    from .model import SimulationDivergedError

    _refuse_overwrite([args.out], args.force)
    model = _load_model(args.model, _check_device(args.device))
    sel = _select_for_model(_load_data(args, model), args, model, need_output=False)
    n = sel.u.shape[0]
    warmup = _warmup(args, model, n, model.max_lag if sel.y is not None else 0, allow_rest=True)
    if warmup and sel.y is None:
        raise CLIError(
            f"--warmup {warmup} needs the measured output in the file; it has only "
            "the inputs (use --warmup 0 to start at rest, or name it with --output)"
        )
    like = {"dtype": model.dtype, "device": model.device}
    u_t = sel.u[None].to(**like)
    factor = args.divergence_factor
    try:
        with torch.no_grad():
            if warmup:
                y_t = sel.y[None, :, None].to(**like)
                y_sim = model.simulate(
                    u_t[:, warmup:], y_t[:, :warmup], u_t[:, :warmup], divergence_factor=factor
                )
            else:
                y_sim = model.simulate(u_t, divergence_factor=factor)
    except SimulationDivergedError as err:
        raise _diverged(err, factor) from err
    sim = [math.nan] * warmup + y_sim[0, :, 0].cpu().tolist()
    y_name = sel.output or (model.signals or {}).get("output") or "y"
    time_name = [] if sel.time is None else [sel.time["name"]]
    header = ["k", *time_name, *sel.inputs, *([y_name] if sel.y is not None else []),
              f"{y_name}_sim"]
    columns = [
        *([] if sel.t is None else [sel.t[:, None]]),
        sel.u,
        *([] if sel.y is None else [sel.y[:, None]]),
    ]
    rows = [",".join(header)]
    for k, values in enumerate(torch.cat(columns, dim=1).tolist()):
        cells = [str(k), *(repr(v) for v in values)]
        cells.append("NaN" if math.isnan(sim[k]) else repr(sim[k]))
        rows.append(",".join(cells))
    write_text_atomic(args.out, "\n".join(rows) + "\n")
    start = "at rest" if not warmup else f"after a {warmup}-sample measured warm-up"
    print(
        f"torchfuzzy simulate: {args.data} ({sel.describe()}); {n - warmup} free-run samples "
        f"{start} written to {args.out}"
    )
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
    demo.add_argument("--force", action="store_true", help="replace an earlier run in OUT")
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
        nargs="+",
        metavar="DATA",
        help="data file: text/CSV (optional header), .npz or .mat; several files are several "
        "recordings, each its own experiment, all of them training",
    )
    fit.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    fit.add_argument(
        "--validate",
        type=Path,
        metavar="FILE",
        help="a whole recording logged during the fit and scored (nothing is chosen on it)",
    )
    fit.add_argument(
        "--test",
        type=Path,
        metavar="FILE",
        help="a whole recording to score the model on; with --test or --validate (or several "
        "DATA files) every DATA file trains whole and --train-fraction is not used",
    )
    _add_columns(fit)
    if fit_settings:
        _add_settings(fit)
    fit.add_argument(
        "--train-fraction",
        type=_fraction,
        default=0.5,
        metavar="F",
        help="fraction of the samples, from the start, that trains (one DATA file only)",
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
        "--force", action="store_true", help="replace the results of an earlier fit in DIR"
    )
    fit.add_argument(
        "--dist-timeout",
        type=float,
        default=300.0,
        metavar="S",
        help="under torchrun: how long a process waits for the others at a collective before it "
        "stops with an error (a process that died or failed)",
    )
    fit.set_defaults(func=_fit)

    ev = sub.add_parser(
        "evaluate",
        formatter_class=defaults,
        help="metrics of a saved model on new data",
        description="One-step prediction and free-run metrics (MSE, RMSE, fit %, error range) "
        "of MODEL on the whole of DATA. The first WARMUP samples are measured history: the "
        "free run starts after them, and both modes are scored on the same samples k >= WARMUP. "
        "With --warmup 0 the free run starts at rest and is scored on every sample (a whole "
        "separate recording), the one-step prediction on k >= max_lag.",
    )
    _add_saved_model_io(
        ev, "measured warm-up samples: 0 (start at rest) or at least the model's max_lag "
        "(default: max_lag)"
    )
    ev.add_argument("--json", action="store_true", help="print the metrics as JSON")
    ev.set_defaults(func=_evaluate)

    sim = sub.add_parser(
        "simulate",
        formatter_class=defaults,
        help="write a saved model's free-run output as CSV",
        description="Free-run simulation of MODEL on the inputs of DATA, written to FILE as CSV "
        "with columns k, the time axis (if DATA has one), the inputs, the measured output (if "
        "DATA has it under the name the model was fitted on, or --output names it) and "
        "<output>_sim (NaN during the warm-up). Without a measured output it starts at rest.",
    )
    _add_saved_model_io(
        sim,
        "measured warm-up samples: 0 starts at rest, otherwise at least max_lag (default: "
        "max_lag with a measured output, else 0)",
    )
    sim.add_argument("--out", type=Path, required=True, metavar="FILE", help="the CSV to write")
    sim.add_argument(
        "--divergence-factor",
        type=_divergence_factor,
        default=100.0,
        metavar="X|none",
        help="stop when |ŷ - c| > X·r, c and r the centre and half-width of the training output "
        "range; 'none' stops only at non-finite values",
    )
    sim.add_argument("--force", action="store_true", help="overwrite FILE")
    sim.set_defaults(func=_simulate)
    return parser


def _one_line(err: BaseException | str) -> str:
    text = " ".join(str(err).split())
    return text or type(err).__name__


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program is, so that it cleans up as after Ctrl-C."""


def _terminate(signum: int, frame: Any) -> NoReturn:
    raise _Terminated


def _command(argv: Sequence[str]) -> str | None:
    """The command word: the first argument that is not an option (the top level has none
    that take a value)."""
    return next((a for a in argv if not a.startswith("-")), None)


def run() -> NoReturn:
    """The ``torchfuzzy`` program (and ``python -m torchfuzzy``): :func:`main`, then exit.

    Before the interpreter's own teardown the heap is frozen (``gc.freeze``): every output is
    written and closed by then, and the final collections over torch's (and, after a
    forward-mode Jacobian, ``torch._dynamo``'s) objects otherwise cost 0.7-1.6 s of every
    command. The exit handlers and stream flushes still run; only cyclic garbage is left to
    the operating system. :func:`main` itself, called from Python, leaves the heap alone.
    """
    import gc

    code = main()
    gc.freeze()
    sys.exit(code)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (2 for usage and data errors)."""
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(fit_settings=_command(argv) == "fit")
    args = parser.parse_args(argv)
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if in_main_thread else None
    saved = warnings.showwarning
    shown = warnings.showwarning = _OneLineWarnings()
    try:
        return int(args.func(args))
    except (CLIError, ValueError, OSError, ImportError) as err:
        print(f"{PROG}: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_USAGE
    except RuntimeError as err:
        if type(err).__name__ != "PeerLostError":  # torchrun: another process failed
            raise
        print(f"{PROG}: error: {_one_line(err)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as err:
        what = "terminated" if isinstance(err, _Terminated) else "interrupted"
        print(
            f"{PROG}: {what}; nothing was left half-written (an output keeps what it held before)",
            file=sys.stderr,
        )
        return 143 if isinstance(err, _Terminated) else 130
    finally:
        warnings.showwarning = saved
        shown.close()
        if in_main_thread:
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)


if __name__ == "__main__":
    sys.exit(main())
