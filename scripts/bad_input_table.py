"""What bad input gets: run a list of bad-input cases and print a Markdown table of the errors.

Each case is a short description and a callable that triggers the error; the callable receives a
scratch directory for the files it needs. The table shows the exception type and the first line
of its message, with the scratch directory replaced by ``<tmp>`` so that the output is stable.
README.md carries this table between ``<!-- bad-input-table:start -->`` and
``<!-- bad-input-table:end -->``; ``tests/test_bad_input_table.py`` keeps the two in step.

    python scripts/bad_input_table.py
"""

from __future__ import annotations

import argparse
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import torch

import torchfuzzy as tf

__all__ = ["CASES", "render", "run_cases"]

F64 = torch.float64


def _data(n: int = 60) -> tuple[torch.Tensor, torch.Tensor]:
    u, y, _ = tf.academic_example(n, seed=1)
    return u, y


def _nan_in_data(tmp: Path) -> None:
    u, y = _data()
    y = y.clone()
    y[7] = float("nan")
    tf.identify(u, y, progress=False)


def _model_file(tmp: Path) -> Path:
    m = tf.FractionalTSModel(1, na=1, nb=1, n_rules=1)
    path = tmp / "model.pt"
    m.save(path)
    return path


def _truncated_model(tmp: Path) -> None:
    path = _model_file(tmp)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    tf.FractionalTSModel.load(path)


def _resume_from_model_file(tmp: Path) -> None:
    u, y = _data()
    tf.identify(u, y, resume=_model_file(tmp), progress=False)


def _non_numeric_cell(tmp: Path) -> None:
    path = tmp / "data.csv"
    path.write_text("u,y\n1.0,2.0\n3.0,abc\n")
    tf.load_table(path)


def _ragged_rows(tmp: Path) -> None:
    path = tmp / "data.txt"
    path.write_text("1 2\n3 4 5\n")
    tf.load_table(path)


def _forward_before_rules(tmp: Path) -> None:
    u, y = _data()
    tf.FractionalTSModel(1, na=2, nb=2)(u, y)


def _simulate_half_warmup(tmp: Path) -> None:
    m = tf.FractionalTSModel(1, na=1, nb=1, n_rules=1)
    u, y = _data()
    m.simulate(u, y_init=y[:5])


def _uncertainty_too_short(tmp: Path) -> None:
    m = tf.FractionalTSModel(1, na=2, nb=2, n_rules=1)
    u, y = _data()
    tf.alpha_uncertainty(m, u[:2], y[:2])


def _zero_width(tmp: Path) -> None:
    scheduler = tf.GaussianScheduler(2, 1)
    scheduler.widths = torch.zeros(2, dtype=F64)


def _samples(n: int, d: int = 2) -> torch.Tensor:
    return torch.randn(n, d, generator=torch.Generator().manual_seed(0), dtype=F64)


CASES: list[tuple[str, Callable[[Path], object]]] = [
    ("NaN in the measured output", _nan_in_data),
    ("integer tensor", lambda tmp: tf.gl_difference(torch.arange(10), 0.5)),
    ("negative order α", lambda tmp: tf.gl_difference(torch.ones(10, dtype=F64), -0.5)),
    (
        "unknown GL method",
        lambda tmp: tf.gl_difference(torch.ones(10, dtype=F64), 0.5, method="circular"),
    ),
    ("α outside its bounds", lambda tmp: tf.FractionalTSModel(1, alpha=2.0)),
    ("alpha0 outside alpha_bounds", lambda tmp: tf.identify(*_data(), alpha0=1.5, progress=False)),
    ("too-short sequence", lambda tmp: tf.identify(*_data(5), progress=False)),
    ("mismatched u/y lengths", lambda tmp: tf.identify(_data(50)[0], _data()[1], progress=False)),
    (
        "output with two channels",
        lambda tmp: tf.FractionalTSModel(1, n_rules=1)(_data()[0], torch.ones(60, 2, dtype=F64)),
    ),
    ("constant input", lambda tmp: tf.identify(torch.ones(60, dtype=F64), _data()[1],
                                               progress=False)),
    ("constant output", lambda tmp: tf.identify(_data()[0], torch.full((60,), 40.0, dtype=F64),
                                                progress=False)),
    ("data of order 1e-310", lambda tmp: tf.identify(*(x * 1e-310 for x in _data()),
                                                     progress=False)),
    ("data of order 1e300", lambda tmp: tf.identify(*(x * 1e300 for x in _data()),
                                                    progress=False)),
    ("unknown input feature basis", lambda tmp: tf.identify(*_data(), input_features="spline",
                                                            progress=False)),
    ("recordings with different input columns", lambda tmp: tf.identify(
        [_data(), (torch.ones(60, 2, dtype=F64), _data()[1])], progress=False)),
    ("a recording shorter than the lags", lambda tmp: tf.identify(
        [_data(), _data(5)], progress=False)),
    ("unknown solver", lambda tmp: tf.identify(*_data(), solver="sgd", progress=False)),
    ("unknown focus", lambda tmp: tf.identify(*_data(), focus="both", progress=False)),
    ("more rules than the data allow", lambda tmp: tf.identify(*_data(), rules=50, progress=False)),
    ("missing data file", lambda tmp: tf.load_table(tmp / "missing.csv")),
    ("non-numeric cell", _non_numeric_cell),
    ("ragged rows", _ragged_rows),
    ("truncated model checkpoint", _truncated_model),
    ("resume from a model file", _resume_from_model_file),
    ("forward before rules", _forward_before_rules),
    ("only half of the warm-up", _simulate_half_warmup),
    ("α's standard error on data no longer than the lags", _uncertainty_too_short),
    ("non-positive width", _zero_width),
    ("an order index no channel uses", lambda tmp: tf.GLDifference(0.5, groups=(0, 2))),
    ("m <= 1 in FCM", lambda tmp: tf.fcm(_samples(10), _samples(2), m=1.0)),
    ("N < c in K-means", lambda tmp: tf.kmeans(_samples(2), _samples(3))),
    ("N < c in FCM", lambda tmp: tf.fcm(_samples(3), 5)),
    ("time split fraction outside (0, 1)", lambda tmp: tf.time_split(*_data(), train_fraction=1.5)),
    ("metric of mismatched shapes", lambda tmp: tf.mse(torch.ones(5), torch.ones(4))),
    ("fewer recordings than processes", lambda tmp: tf.distributed.shard_bounds(3, 4, 0)),
]


def run_cases(tmp: Path) -> list[tuple[str, BaseException | None]]:
    """Run every case in ``tmp``; returns ``(description, exception or None)`` pairs."""
    results: list[tuple[str, BaseException | None]] = []
    for description, trigger in CASES:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                trigger(tmp)
        except Exception as err:  # the table reports whatever comes out, that is its point
            results.append((description, err))
        else:
            results.append((description, None))
    return results


def _cell(text: str) -> str:
    return text.replace("|", "\\|").strip()


def render() -> str:
    """The Markdown table ``| Case | Exception | Message |``, one row per case."""
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        results = run_cases(tmp)
        roots = sorted({str(tmp), str(tmp.resolve())}, key=len, reverse=True)
        lines = ["| Case | Exception | Message |", "|---|---|---|"]
        for description, err in results:
            if err is None:
                name, message = "(none)", "no error was raised"
            else:
                name = type(err).__name__
                message = (str(err).splitlines() or [""])[0]
                for root in roots:
                    message = message.replace(root, "<tmp>")
            lines.append(f"| {_cell(description)} | `{name}` | {_cell(message)} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args(argv)
    print(render(), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
