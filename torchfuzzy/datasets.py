"""Data: the paper's academic example, file loaders and the time split.

The generator is seeded and self-contained; files are read from a path the caller gives (nothing
is downloaded, nothing is shipped).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from .functional import _gl_difference, gl_weights

__all__ = [
    "DAISY_ROBOT_ARM_HINT",
    "Table",
    "academic_example",
    "load_daisy",
    "load_io",
    "load_table",
    "time_split",
]

DAISY_ROBOT_ARM_HINT = (
    "The DaISy flexible robot arm recording (DaISy 96-009, 1024 x 2: torque in, acceleration out) "
    "is not shipped with torchfuzzy. It comes from the DaISy database of KU Leuven ESAT/SISTA "
    "(file mechanical/robot_arm.dat.gz) and public copies of it (for example SLICOT's "
    "robot_arm_dat.mat); save it as a two-column text file and pass its path."
)


def academic_example(
    n: int = 1000,
    seed: int = 1,
    noise_var: float = 0.01,
    *,
    alpha: float = 0.6,
) -> tuple[Tensor, Tensor, Tensor]:
    """The paper's academic system (section 4.1, SPEC §5.1), simulated from rest.

        y0(k) = a1 Δ^α y0(k-1) + a2 Δ^α y0(k-2) Δ^α y0(k-1) + b1 Δ^α u(k-1) + b2 Δ^α u(k-2)
                + p2 b1 Δ^α[u²](k-1) + p2 b2 Δ^α[u²](k-2),        y(k) = y0(k) + v(k)

    with a = (0.1, 0.2), b = (0.4, 0.2), p2 = 0.5, u ~ N(0, 1) and v ~ N(0, noise_var) white,
    zero initial history (y0(k) = u(k) = 0 for k < 0).

    Args:
        n: number of samples.
        seed: seed of the generator (``numpy.random.default_rng``): u is drawn first, then v.
        noise_var: variance of the output noise v (0 gives y = y0).
        alpha: the true fractional order.

    Returns:
        ``(u, y, y0)``: 1-D float64 tensors of length ``n``.

    Raises:
        ValueError: n < 3, a negative or non-finite noise variance, or α <= 0.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 3:
        raise ValueError(f"n must be an int >= 3, got {n!r}")
    if not (math.isfinite(noise_var) and noise_var >= 0):
        raise ValueError(f"noise_var must be finite and >= 0, got {noise_var!r}")
    if not (math.isfinite(alpha) and alpha > 0):
        raise ValueError(f"alpha must be positive, got {alpha!r}")
    a1, a2, b1, b2, p2 = 0.1, 0.2, 0.4, 0.2, 0.5
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    v = rng.standard_normal(n) * math.sqrt(noise_var)

    alpha_t = torch.tensor(alpha, dtype=torch.float64)
    inputs = torch.from_numpy(np.stack([u, u**2]))
    du, du2 = _gl_difference(inputs, alpha_t).numpy()
    w = gl_weights(alpha, n).numpy()

    # The output recursion feeds Δ^α y0 back, so it is a plain loop over the long-memory sum.
    y0 = np.zeros(n)
    dy0 = np.zeros(n)
    for k in range(n):
        d1 = dy0[k - 1] if k >= 1 else 0.0
        d2 = dy0[k - 2] if k >= 2 else 0.0
        value = a1 * d1 + a2 * d2 * d1
        if k >= 1:
            value += b1 * du[k - 1] + p2 * b1 * du2[k - 1]
        if k >= 2:
            value += b2 * du[k - 2] + p2 * b2 * du2[k - 2]
        y0[k] = value
        dy0[k] = np.dot(w[: k + 1], y0[k::-1])
    y = y0 + v
    return torch.from_numpy(u), torch.from_numpy(y), torch.from_numpy(y0)


@dataclass
class Table:
    """A numeric table read from a file: ``data`` is ``(rows, columns)`` float64."""

    data: Tensor
    columns: list[str] = field(default_factory=list)
    path: str = ""

    def column(self, key: int | str) -> Tensor:
        """One column by index (negative allowed) or by header name."""
        return self.data[:, self.index(key)]

    def index(self, key: int | str) -> int:
        """The non-negative index of a column given by index or header name.

        Raises:
            ValueError: no such column (the valid ones are listed).
        """
        n = self.data.shape[1]
        if isinstance(key, str) and key in self.columns:
            return self.columns.index(key)
        if isinstance(key, str) and key.lstrip("-").isdigit():
            key = int(key)
        if isinstance(key, int) and not isinstance(key, bool) and -n <= key < n:
            return key % n
        names = f" or one of {self.columns}" if self.columns else ""
        raise ValueError(
            f"column {key!r} does not exist in {self.path or 'the table'}: it has {n} column(s); "
            f"use an index 0..{n - 1}{names}"
        )


def load_table(path: str | Path, *, key: str | None = None) -> Table:
    """Read a numeric table from a text/CSV file, a ``.npz`` or (with scipy) a ``.mat`` file.

    Text files: whitespace, comma, semicolon or tab separated, an optional header line of column
    names, blank lines and lines starting with ``#`` or ``%`` skipped.
    ``.npz``/``.mat``: the only 2-D numeric array, or several 1-D arrays of one length (columns
    in stored order), or the array named ``key``.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: a non-numeric cell (its line and column are named), ragged rows, fewer than
            one row, or an ambiguous archive without ``key``.
        ImportError: a ``.mat`` file without scipy installed.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such data file: {path}")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
        data, columns = _from_arrays(arrays, key, path)
    elif suffix == ".mat":
        try:
            from scipy.io import loadmat
        except ImportError:
            raise ImportError(
                f"reading {path} needs scipy: pip install scipy (or the [test] extra)"
            ) from None
        raw = loadmat(path)
        arrays = {k: v for k, v in raw.items() if not k.startswith("__")}
        data, columns = _from_arrays(arrays, key, path)
    else:
        data, columns = _parse_text(path)
    if data.ndim != 2 or data.shape[0] < 1:
        raise ValueError(f"{path}: expected a table with at least one row, got shape {data.shape}")
    if not np.isfinite(data).all():
        row, col = np.argwhere(~np.isfinite(data))[0]
        raise ValueError(f"{path}: non-finite value {data[row, col]} at row {row}, column {col}")
    return Table(torch.from_numpy(np.ascontiguousarray(data, dtype=np.float64)), columns, str(path))


def load_io(
    path: str | Path,
    *,
    inputs: list[int | str] | None = None,
    output: int | str = -1,
    key: str | None = None,
) -> tuple[Tensor, Tensor]:
    """Input and output columns of a data file as ``(u, y)``.

    Args:
        path: any file :func:`load_table` reads.
        inputs: the input columns (indices or header names); default: every column but ``output``.
        output: the output column (default: the last).
        key: the array name inside a ``.npz``/``.mat`` archive.

    Returns:
        ``u`` of shape ``(time, n_inputs)`` and ``y`` of shape ``(time,)``, float64.
    """
    table = load_table(path, key=key)
    out_index = table.index(output)
    y = table.column(out_index)
    if inputs is None:
        inputs = [i for i in range(table.data.shape[1]) if i != out_index]
    if not inputs:
        raise ValueError(f"{path}: needs at least one input column besides the output")
    u = torch.stack([table.column(c) for c in inputs], dim=-1)
    return u, y


def load_daisy(path: str | Path) -> tuple[Tensor, Tensor]:
    """A two-column DaISy recording (column 1 input, column 2 output) as 1-D ``(u, y)``.

    Raises:
        FileNotFoundError: the file is missing; the message says where the robot-arm data
            comes from.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such data file: {path}. {DAISY_ROBOT_ARM_HINT}")
    table = load_table(path)
    if table.data.shape[1] < 2:
        raise ValueError(
            f"{path}: a DaISy file needs input and output columns, got {table.data.shape[1]}"
        )
    return table.data[:, 0].clone(), table.data[:, 1].clone()


def time_split(
    u: Tensor, y: Tensor, *, train_fraction: float = 0.5
) -> tuple[tuple[Tensor, Tensor], tuple[Tensor, Tensor]]:
    """Split in time, never at random: the first part trains, the rest tests (SPEC §5).

    The time axis is the first for 1-D/2-D signals and the second for ``(batch, time, ch)``.

    Returns:
        ``((u_train, y_train), (u_test, y_test))``.

    Raises:
        ValueError: a fraction outside (0, 1), mismatched lengths, or an empty part.
    """
    if not (0.0 < train_fraction < 1.0):
        raise ValueError(f"train_fraction must lie in (0, 1), got {train_fraction!r}")
    dims = [1 if t.ndim == 3 else 0 for t in (u, y)]
    lengths = [t.shape[d] for t, d in zip((u, y), dims)]
    if lengths[0] != lengths[1]:
        raise ValueError(f"u and y must have the same length, got {lengths[0]} and {lengths[1]}")
    n_train = round(lengths[0] * train_fraction)
    if not 0 < n_train < lengths[0]:
        raise ValueError(
            f"train_fraction={train_fraction} of {lengths[0]} samples leaves an empty part"
        )
    train = tuple(t.narrow(d, 0, n_train) for t, d in zip((u, y), dims))
    test = tuple(t.narrow(d, n_train, t.shape[d] - n_train) for t, d in zip((u, y), dims))
    return (train[0], train[1]), (test[0], test[1])


def _from_arrays(
    arrays: dict[str, np.ndarray], key: str | None, path: Path
) -> tuple[np.ndarray, list[str]]:
    numeric = {
        k: np.asarray(v)
        for k, v in arrays.items()
        if np.asarray(v).dtype.kind in "fiu" and np.asarray(v).size > 0
    }
    if key is not None:
        if key not in arrays:
            raise ValueError(f"{path}: no array named {key!r}; it holds {sorted(arrays)}")
        arr = np.asarray(arrays[key], dtype=np.float64)
        return (arr[:, None] if arr.ndim == 1 else arr), []
    two_d = {k: v for k, v in numeric.items() if v.ndim == 2 and min(v.shape) > 1}
    if len(two_d) == 1:
        return next(iter(two_d.values())).astype(np.float64), []
    vectors = {k: v.reshape(-1) for k, v in numeric.items() if v.ndim == 1 or min(v.shape) == 1}
    if not two_d and vectors and len({v.size for v in vectors.values()}) == 1:
        return np.stack(list(vectors.values()), axis=1).astype(np.float64), list(vectors)
    raise ValueError(
        f"{path}: cannot tell which array holds the data (found {sorted(arrays)}); pass key=NAME"
    )


def _parse_text(path: Path) -> tuple[np.ndarray, list[str]]:
    rows: list[list[float]] = []
    columns: list[str] = []
    sep: str | None = None
    with path.open("r", encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            text = line.strip()
            if not text or text[0] in "#%":
                continue
            if sep is None:
                sep = next((s for s in (",", ";", "\t") if s in text), "")
            cells = [c.strip() for c in (text.split(sep) if sep else text.split())]
            try:
                values = [float(c) for c in cells]
            except ValueError:
                if not rows and not columns:
                    columns = cells  # a header line
                    continue
                bad = next(i for i, c in enumerate(cells) if not _is_float(c))
                raise ValueError(
                    f"{path}, line {lineno}, column {bad + 1}: {cells[bad]!r} is not a number"
                ) from None
            width = len(columns) or (len(rows[0]) if rows else len(values))
            if len(values) != width:
                raise ValueError(
                    f"{path}, line {lineno}: expected {width} values, got {len(values)}"
                )
            rows.append(values)
    if not rows:
        raise ValueError(f"{path}: no numeric rows found")
    return np.asarray(rows, dtype=np.float64), columns


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
