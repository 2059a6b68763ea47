"""Run monitoring: a small :class:`Logger` protocol, a no-op logger and a TensorBoard one.

Logging is injected, never global: code that can report progress takes a ``logger`` argument
(default :class:`NullLogger`), and no writer exists, no file is written, and TensorBoard is not
even imported until a :class:`TensorBoardLogger` writes its first record. :func:`read_scalars`
and :func:`read_tags` read a run back without the TensorBoard UI (for tests, and for checking a
run from a script).

Tags are the caller's: ``"J/train"``, ``"J/test"``, ``"alpha"``, ``"lambda"``, ...; a ``/``
groups them in TensorBoard's UI.
"""

from __future__ import annotations

import io
import numbers
import os
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

if TYPE_CHECKING:  # only for annotations: importing these is what the laziness avoids
    from matplotlib.figure import Figure
    from torch.utils.tensorboard import SummaryWriter

__all__ = [
    "Logger",
    "NullLogger",
    "TensorBoardLogger",
    "make_logger",
    "read_scalars",
    "read_tags",
]


@runtime_checkable
class Logger(Protocol):
    """What identification code may call on a logger. ``step`` is the iteration number."""

    def scalars(self, step: int, values: Mapping[str, float]) -> None:
        """Record each ``name: value`` pair as a scalar at ``step``."""

    def histogram(self, tag: str, values: Tensor | np.ndarray, step: int) -> None:
        """Record the distribution of ``values`` (any shape) at ``step``."""

    def figure(self, tag: str, fig: Figure, step: int) -> None:
        """Record a rendered matplotlib figure at ``step``."""

    def text(self, tag: str, text: str, step: int) -> None:
        """Record a (markdown) text at ``step``."""

    def hparams(self, hparams: Mapping[str, Any], metrics: Mapping[str, float]) -> None:
        """Record the run's settings and its final metrics, for comparing runs."""

    def flush(self) -> None:
        """Write pending records out."""

    def close(self) -> None:
        """Flush and release resources; further records are an error."""


class NullLogger:
    """A logger that does nothing (the default): no writer, no files, no imports."""

    def scalars(self, step: int, values: Mapping[str, float]) -> None:
        pass

    def histogram(self, tag: str, values: Tensor | np.ndarray, step: int) -> None:
        pass

    def figure(self, tag: str, fig: Figure, step: int) -> None:
        pass

    def text(self, tag: str, text: str, step: int) -> None:
        pass

    def hparams(self, hparams: Mapping[str, Any], metrics: Mapping[str, float]) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> NullLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return "NullLogger()"


def _check_step(step: object) -> int:
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)):
        raise TypeError(f"step must be an int, got {step!r}")
    if step < 0:
        raise ValueError(f"step must be >= 0, got {step}")
    return int(step)


def _check_tag(tag: object) -> str:
    if not isinstance(tag, str) or not tag:
        raise ValueError(f"tag must be a non-empty string, got {tag!r}")
    return tag


def _as_float(value: object, name: str) -> float:
    if isinstance(value, Tensor):
        if value.numel() != 1:
            raise ValueError(f"{name} must be a scalar, got a tensor of shape {tuple(value.shape)}")
        return float(value.detach().cpu().reshape(()))
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number, got {value!r}") from None


def _hparam_value(value: object) -> int | float | str:
    """Coerce to a type TensorBoard's hparams plugin accepts: a number or a string."""
    if isinstance(value, (bool, np.bool_)):
        # torch's hparams() tests int before bool and would record True as 1.0.
        return str(bool(value))
    if isinstance(value, Tensor) and value.numel() == 1:
        value = value.detach().cpu().reshape(()).item()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    if isinstance(value, str):
        return value
    # None, tuples, lists, paths, dtypes, ...: their text is what a reader wants to compare.
    return str(value)


class TensorBoardLogger:
    """A :class:`Logger` writing TensorBoard event files into one run directory.

    The :class:`~torch.utils.tensorboard.SummaryWriter` (and with it TensorBoard itself) is
    created lazily, on the first record, so constructing a logger that is never used writes
    nothing. All records, hyperparameters included, go to the same event file in ``log_dir``;
    view them with ``tensorboard --logdir <parent of log_dir>``.

    Use it as a context manager, or call :meth:`close` when done::

        with TensorBoardLogger("runs/academic") as log:
            log.scalars(0, {"J/train": 0.02, "alpha": 0.5})

    Args:
        log_dir: the run directory (created on the first record).
        flush_secs: how often pending records are written out, in seconds.
        max_queue: how many records are buffered before a write.

    Raises:
        ValueError: ``flush_secs`` or ``max_queue`` is not positive.
    """

    def __init__(
        self, log_dir: str | os.PathLike[str], *, flush_secs: float = 10.0, max_queue: int = 10
    ) -> None:
        if not flush_secs > 0:
            raise ValueError(f"flush_secs must be positive, got {flush_secs!r}")
        if isinstance(max_queue, bool) or not isinstance(max_queue, int) or max_queue < 1:
            raise ValueError(f"max_queue must be a positive int, got {max_queue!r}")
        self.log_dir = Path(log_dir)
        self.flush_secs = flush_secs
        self.max_queue = max_queue
        self._writer: SummaryWriter | None = None
        self._closed = False

    @property
    def writer(self) -> SummaryWriter:
        """The underlying ``SummaryWriter``, created on first access."""
        if self._closed:
            raise RuntimeError(f"this TensorBoardLogger ({self.log_dir}) is closed")
        if self._writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(
                log_dir=str(self.log_dir), max_queue=self.max_queue, flush_secs=self.flush_secs
            )
        return self._writer

    def scalars(self, step: int, values: Mapping[str, float]) -> None:
        """Record each ``name: value`` (numbers or one-element tensors) as a scalar at ``step``.

        Raises:
            TypeError: a value is not a number, or ``step`` not an int.
            ValueError: a name is empty, or a tensor value has several elements.
        """
        step = _check_step(step)
        if not isinstance(values, Mapping):
            raise TypeError(f"values must be a dict of name: number, got {type(values).__name__}")
        converted = {_check_tag(k): _as_float(v, f"values[{k!r}]") for k, v in values.items()}
        for tag, value in converted.items():
            self.writer.add_scalar(tag, value, step)

    def histogram(self, tag: str, values: Tensor | np.ndarray, step: int) -> None:
        """Record the distribution of ``values`` (detached and moved to the CPU; any shape).

        Raises:
            ValueError: ``values`` is empty or has no finite entry.
        """
        tag, step = _check_tag(tag), _check_step(step)
        if isinstance(values, Tensor):
            arr = values.detach().to("cpu", torch.float64).numpy()
        else:
            arr = np.asarray(values, dtype=np.float64)
        arr = arr.reshape(-1)
        arr = arr[np.isfinite(arr)]
        if arr.size == 0:
            raise ValueError(f"histogram {tag!r} has no finite values to record")
        self.writer.add_histogram(tag, arr, step)

    def figure(self, tag: str, fig: Figure, step: int) -> None:
        """Record ``fig`` as an image. The figure stays open and keeps its own canvas.

        It is rendered through ``savefig`` rather than ``SummaryWriter.add_figure``, which
        imports pyplot, swaps the figure's canvas for an Agg one and closes it through pyplot.
        """
        from matplotlib.figure import Figure
        from matplotlib.image import imread

        tag, step = _check_tag(tag), _check_step(step)
        if not isinstance(fig, Figure):
            raise TypeError(f"fig must be a matplotlib.figure.Figure, got {type(fig).__name__}")
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        buf.seek(0)
        rgba = imread(buf, format="png")  # float32 in [0, 1], (height, width, 4)
        rgb = np.round(rgba[..., :3] * 255.0).astype(np.uint8)
        self.writer.add_image(tag, rgb, step, dataformats="HWC")

    def text(self, tag: str, text: str, step: int) -> None:
        """Record ``text`` (rendered as markdown by TensorBoard) at ``step``."""
        tag, step = _check_tag(tag), _check_step(step)
        self.writer.add_text(tag, str(text), step)

    def hparams(self, hparams: Mapping[str, Any], metrics: Mapping[str, float]) -> None:
        """Record the run's settings and final metrics for TensorBoard's HParams tab.

        Call it once per run. Values are coerced to what the plugin accepts: ints and floats
        stay, one-element tensors and numpy scalars become numbers, bools become ``"True"`` /
        ``"False"`` (torch would record them as 1.0 / 0.0), anything else (``None``, tuples,
        paths) its ``str``. The records go to this run's own event file, unlike
        ``SummaryWriter.add_hparams``, which opens a timestamped sub-run. The metrics are also
        written as scalars at step 0, which is where the plugin looks for them, so give them
        tags of their own (e.g. ``"hparam/J_test"``), not ones also logged with
        :meth:`scalars`.

        Raises:
            TypeError: a metric is not a number.
            ValueError: a name is empty.
        """
        from torch.utils.tensorboard.summary import hparams as hparams_summary

        hp = {_check_tag(str(k)): _hparam_value(v) for k, v in hparams.items()}
        mt = {_check_tag(k): _as_float(v, f"metrics[{k!r}]") for k, v in metrics.items()}
        writer = self.writer
        experiment, start, end = hparams_summary(hp, mt)
        for summary in (experiment, start, end):
            writer.file_writer.add_summary(summary)
        for tag, value in mt.items():
            writer.add_scalar(tag, value, 0)

    def flush(self) -> None:
        """Write pending records to disk (no-op before the first record)."""
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        """Flush and close the writer; safe to call twice. Later records raise RuntimeError."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        self._closed = True

    def __enter__(self) -> TensorBoardLogger:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"TensorBoardLogger({str(self.log_dir)!r}, flush_secs={self.flush_secs!r})"


def make_logger(log_dir: str | os.PathLike[str] | None, **kwargs: Any) -> Logger:
    """A :class:`TensorBoardLogger` writing to ``log_dir``, or a :class:`NullLogger` for None.

    Args:
        log_dir: the run directory, or None for no logging.
        **kwargs: passed to :class:`TensorBoardLogger`.
    """
    if log_dir is None:
        return NullLogger()
    return TensorBoardLogger(log_dir, **kwargs)


def _accumulator(log_dir: str | os.PathLike[str]) -> Any:
    from tensorboard.backend.event_processing import event_accumulator as ea

    path = Path(log_dir)
    if not path.is_dir():
        raise FileNotFoundError(f"log directory {str(path)!r} does not exist")
    if not any(p.name.startswith("events.out.tfevents") for p in path.iterdir()):
        raise FileNotFoundError(
            f"no TensorBoard event file in {str(path)!r}; was anything logged, and is this the "
            "run directory itself (not its parent)?"
        )
    # 0 keeps every record of a kind (the default keeps a sample).
    guidance = {ea.SCALARS: 0, ea.HISTOGRAMS: 0, ea.IMAGES: 0, ea.TENSORS: 0}
    acc = ea.EventAccumulator(str(path), size_guidance=guidance)
    acc.Reload()
    return acc


def read_scalars(log_dir: str | os.PathLike[str]) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of one run directory, as ``{tag: [(step, value), ...]}`` in write order.

    Values come back as TensorBoard stored them, in float32 precision.

    Args:
        log_dir: a run directory (the ``log_dir`` of a :class:`TensorBoardLogger`); event files
            in subdirectories are other runs and are not read.

    Raises:
        FileNotFoundError: the directory does not exist or holds no event file.
    """
    acc = _accumulator(log_dir)
    out: dict[str, list[tuple[int, float]]] = {}
    for tag in acc.Tags()["scalars"]:
        out[tag] = [(int(e.step), float(e.value)) for e in acc.Scalars(tag)]
    return out


def read_tags(log_dir: str | os.PathLike[str]) -> dict[str, list[str]]:
    """The tags of one run directory by kind: ``scalars``, ``histograms``, ``images``,
    ``text`` and ``hparams`` (the latter holds the plugin's internal ``_hparams_/...`` tags when
    hyperparameters were recorded, and is empty otherwise). Each list is sorted.

    Raises:
        FileNotFoundError: the directory does not exist or holds no event file.
    """
    acc = _accumulator(log_dir)
    tags = acc.Tags()
    return {
        "scalars": sorted(tags["scalars"]),
        "histograms": sorted(tags["histograms"]),
        "images": sorted(tags["images"]),
        # add_text stores tag "x" as "x/text_summary"; give back the tag the caller wrote.
        "text": sorted(t.removesuffix("/text_summary") for t in _plugin_tags(acc, "text")),
        "hparams": _plugin_tags(acc, "hparams"),
    }


def _plugin_tags(acc: Any, plugin: str) -> list[str]:
    try:
        return sorted(acc.PluginTagToContent(plugin))
    except KeyError:  # no record of that plugin in the run
        return []
