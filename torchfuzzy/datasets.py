"""Data: the paper's academic example, known-truth fractional systems, file loaders, time split.

The generators are seeded and self-contained; files are read from a path the caller gives (nothing
is downloaded, nothing is shipped).
"""

from __future__ import annotations

import gzip
import math
import os
import re
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ._checks import check_option
from .functional import _gl_difference, _next_fast_len, gl_weights

__all__ = [
    "DAISY_ROBOT_ARM_HINT",
    "EXCITATIONS",
    "NONLINEARITIES",
    "Table",
    "academic_example",
    "fractional_hammerstein",
    "fractional_narx",
    "is_time_name",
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
    square: str = "inside",
) -> tuple[Tensor, Tensor, Tensor]:
    """The paper's academic system (section 4.1, SPEC §5.1), simulated from rest.

        y0(k) = a1 Δ^α y0(k-1) + a2 Δ^α y0(k-2) Δ^α y0(k-1) + b1 Δ^α u(k-1) + b2 Δ^α u(k-2)
                + p2 b1 Δ^α[u²](k-1) + p2 b2 Δ^α[u²](k-2),        y(k) = y0(k) + v(k)

    with a = (0.1, 0.2), b = (0.4, 0.2), p2 = 0.5, u ~ N(0, 1) and v ~ N(0, noise_var) white,
    zero initial history (y0(k) = u(k) = 0 for k < 0).

    Lengths: the product term makes the system only locally stable. A long enough white input
    eventually drives it out of its basin, and y0 then overflows within about ten samples; such
    a run raises ``ValueError`` (at the first |y0| > 10; bounded runs stay below 6), so every
    returned sequence is the bounded system. At α = 0.6, seed 1 (the default) is bounded for
    n <= 4920, every seed of 0–99 for n <= 700, and 30 of them (0, 4, 5, 8, 12, …) to
    n = 20 000; larger α escapes sooner (at α = 0.8, seed 1 at sample 296).

    Args:
        n: number of samples.
        seed: seed of the generator (``numpy.random.default_rng``): u is drawn first, then v.
        noise_var: variance of the output noise v (0 gives y = y0).
        alpha: the true fractional order.
        square: where the paper's u² sits, which its notation leaves open: ``"inside"`` the
            difference, Δ^α[u²] (SPEC §5.1's reading: a fractional Hammerstein term), or
            ``"outside"``, (Δ^α u)² (a static nonlinearity after the fractional dynamics).

    Returns:
        ``(u, y, y0)``: 1-D float64 tensors of length ``n``.

    Raises:
        ValueError: n < 3, a negative or non-finite noise variance, α <= 0, an unknown
            ``square``, or a run whose product term blows up before sample ``n`` (the message
            says where, and which lengths work with that seed).
    """
    _check_length(n)
    if not (math.isfinite(noise_var) and noise_var >= 0):
        raise ValueError(f"noise_var must be finite and >= 0, got {noise_var!r}")
    if not (math.isfinite(alpha) and alpha > 0):
        raise ValueError(f"alpha must be positive, got {alpha!r}")
    a1, a2, b1, b2, p2 = 0.1, 0.2, 0.4, 0.2, 0.5
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    v = rng.standard_normal(n) * math.sqrt(noise_var)

    check_option(square, SQUARES, "square")
    du, du2 = _gl_difference(torch.from_numpy(np.stack([u, u**2])), _alpha(alpha)).numpy()
    if square == "outside":
        du2 = du**2

    def step(k: int, dy0: np.ndarray) -> float:
        d1 = dy0[k - 1] if k >= 1 else 0.0
        d2 = dy0[k - 2] if k >= 2 else 0.0
        value = a1 * d1 + a2 * d2 * d1
        if k >= 1:
            value += b1 * du[k - 1] + p2 * b1 * du2[k - 1]
        if k >= 2:
            value += b2 * du[k - 2] + p2 * b2 * du2[k - 2]
        return value

    with np.errstate(over="ignore", invalid="ignore"):  # an escape is reported below
        y0, _ = _gl_feedback(n, alpha, step)
    escaped = np.flatnonzero(~(np.abs(y0) < _ACADEMIC_ESCAPE))
    if escaped.size:
        k = int(escaped[0])
        raise ValueError(
            f"academic_example(n={n}, seed={seed}, alpha={alpha}): the product term "
            f"a2·Δ^α y0(k-2)·Δ^α y0(k-1) blows up at sample {k} (|y0| > {_ACADEMIC_ESCAPE:g}, "
            "then overflow): this input drives the locally stable system out of its basin. "
            f"Use n <= {k} with this seed, or another seed (square='inside' at alpha=0.6: every "
            "seed is bounded "
            "for n <= 700, seed 1 for n <= 4920, and seeds 0, 4, 5, 8 to n = 20000)"
        )
    y = y0 + v
    return torch.from_numpy(u), torch.from_numpy(y), torch.from_numpy(y0)


# |y0| beyond this has left the academic system's basin: bounded runs stay below 6 (seeds 0-99,
# α <= 0.8), and an escaping one overflows a few samples after passing it.
_ACADEMIC_ESCAPE = 10.0

SQUARES = ("inside", "outside")

# Static nonlinearities of the Hammerstein generator, applied to the input before the dynamics.
NONLINEARITIES: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "identity": lambda u: u,
    "tanh": lambda u: np.tanh(2.0 * u),
    "saturation": lambda u: np.clip(u, -0.5, 1.0),  # asymmetric, with kinks
    "quadratic": lambda u: u + 0.5 * u * u,
}
EXCITATIONS = ("steps", "filtered_noise", "white")
# Levels of "steps" are held for a random 10..40 samples; "filtered_noise" is a unit-variance
# first-order low-pass of white noise with this pole.
_STEP_HOLD = (10, 40)
_NOISE_POLE = 0.8


def fractional_hammerstein(
    n: int = 1000,
    *,
    alpha: float,
    nonlinearity: str = "tanh",
    excitation: str = "steps",
    noise: float = 0.01,
    seed: int = 1,
    alpha_u: float | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """A fractional Hammerstein system with a known order α: a static nonlinearity, then linear
    fractional dynamics in the model's own regressor form (SPEC §2, eq 9):

        v(k) = f(u(k)),
        y0(k) = -a1 Δ^α y0(k-1) - a2 Δ^α y0(k-2) + b1 Δ^β v(k-1) + b2 Δ^β v(k-2),
        y(k) = y0(k) + e(k)

    β = α (commensurate), or ``alpha_u``: a non-commensurate system, one order for the output
    and another for the input (``FractionalTSModel(separate_orders=True)``'s class).

    with a = (-0.35, 0.1), b = (1, 0.5) and zero initial history. For 0 < α <= 1 the weights
    satisfy Σ_i |w_i| <= 2, so |Δ^α x(k)| <= 2 max|x| and the recursion is a contraction
    (2 (|a1| + |a2|) = 0.9): |y0| <= 2 (|b1| + |b2|) max|v| / (1 - 0.9) for every seed and length.
    With ``nonlinearity="identity"`` it is a linear fractional ARX.

    Args:
        n: number of samples.
        alpha: the true fractional order, 0 < α <= 1.
        alpha_u: the input's order β, 0 < β <= 1 (``None``: α). The bound holds for it too.
        nonlinearity: f, one of :data:`NONLINEARITIES`: ``"tanh"`` (tanh 2u), ``"saturation"``
            (u clipped to [-0.5, 1]), ``"quadratic"`` (u + u²/2) or ``"identity"``.
        excitation: u, one of :data:`EXCITATIONS`: ``"steps"`` (levels uniform in [-1, 1], each
            held 10..40 samples), ``"filtered_noise"`` (white noise through a unit-variance
            first-order low-pass, pole 0.8) or ``"white"`` (N(0, 1)).
        noise: variance of the white Gaussian output noise e as a fraction of the variance of y0
            (0 gives y = y0).
        seed: seed of the generator (``numpy.random.default_rng``): u is drawn first, then e.

    Returns:
        ``(u, y, y0)``: input, measured output and noise-free output.

    Shape:
        each 1-D float64 of length ``n``.

    Raises:
        ValueError: n < 3, α or β outside (0, 1], an unknown nonlinearity or excitation (the
            valid names are listed), or a negative or non-finite noise fraction.
    """
    _check_length(n)
    _check_order(alpha)
    if alpha_u is not None:
        _check_order(alpha_u, "alpha_u")
    check_option(nonlinearity, NONLINEARITIES, "nonlinearity")
    _check_noise(noise)
    rng = np.random.default_rng(seed)
    u = _excitation(excitation, n, rng)
    a1, a2, b1, b2 = -0.35, 0.1, 1.0, 0.5
    beta = alpha if alpha_u is None else alpha_u
    dv = _gl_difference(torch.from_numpy(NONLINEARITIES[nonlinearity](u)), _alpha(beta)).numpy()

    def step(k: int, dy0: np.ndarray) -> float:
        value = 0.0
        if k >= 1:
            value += -a1 * dy0[k - 1] + b1 * dv[k - 1]
        if k >= 2:
            value += -a2 * dy0[k - 2] + b2 * dv[k - 2]
        return value

    y0, _ = _gl_feedback(n, alpha, step)
    return _measured(u, y0, noise, rng)


def fractional_narx(
    n: int = 1000,
    *,
    alpha: float = 0.5,
    excitation: str = "filtered_noise",
    noise: float = 0.01,
    seed: int = 1,
) -> tuple[Tensor, Tensor, Tensor]:
    """A fractional NARX system with a known order α, nonlinear in Δ^α y0 (like the academic
    example, but bounded for every input):

        y0(k) = 0.5 tanh(Δ^α y0(k-1)) - 0.2 Δ^α y0(k-2) + 0.6 Δ^α u(k-1) + 0.3 Δ^α u(k-2)
                - 0.4 tanh(Δ^α y0(k-1)) Δ^α u(k-1),        y(k) = y0(k) + e(k)

    with zero initial history. The tanh terms are bounded and the only linear feedback is
    contractive (2 · 0.2 < 1, since |Δ^α x| <= 2 max|x| for 0 < α <= 1), so
    |y0| <= (0.5 + 2.6 max|u|) / 0.6 for every seed and length.

    Args:
        n: number of samples.
        alpha: the true fractional order, 0 < α <= 1.
        excitation: u, one of :data:`EXCITATIONS` (see :func:`fractional_hammerstein`).
        noise: variance of the white Gaussian output noise e as a fraction of the variance of y0.
        seed: seed of the generator (``numpy.random.default_rng``): u is drawn first, then e.

    Returns:
        ``(u, y, y0)``: input, measured output and noise-free output.

    Shape:
        each 1-D float64 of length ``n``.

    Raises:
        ValueError: n < 3, α outside (0, 1], an unknown excitation, or a negative or non-finite
            noise fraction.
    """
    _check_length(n)
    _check_order(alpha)
    _check_noise(noise)
    rng = np.random.default_rng(seed)
    u = _excitation(excitation, n, rng)
    du = _gl_difference(torch.from_numpy(u), _alpha(alpha)).numpy()

    def step(k: int, dy0: np.ndarray) -> float:
        if k == 0:
            return 0.0
        s1 = math.tanh(dy0[k - 1])
        value = 0.5 * s1 + 0.6 * du[k - 1] - 0.4 * s1 * du[k - 1]
        if k >= 2:
            value += -0.2 * dy0[k - 2] + 0.3 * du[k - 2]
        return value

    y0, _ = _gl_feedback(n, alpha, step)
    return _measured(u, y0, noise, rng)


# Within a block the running GL sum is a plain dot product; the far past's share of a whole block
# is one FFT product. A sequence of at most one block is summed exactly as the plain loop sums it.
_FEEDBACK_BLOCK = 4096


def _gl_feedback(
    n: int, alpha: float, step: Callable[[int, np.ndarray], float]
) -> tuple[np.ndarray, np.ndarray]:
    """Run a recursion that feeds its own GL difference back: y(k) = step(k, dy) for k = 0..n-1,
    where ``dy[j] = Δ^α y(j)`` (zero initial history) is filled in for every j < k.

    The long-memory sum over the whole past makes a plain loop O(n²) with a large constant (four
    minutes at n = 1e5); blockwise it is O(n·B + (n/B)·n log n), seconds at n = 1e5.

    Returns:
        ``(y, dy)``, float64 arrays of length ``n``.
    """
    w = gl_weights(alpha, n).numpy()
    # numpy's single-threaded FFT: torch's threads contend on a busy machine, and this runs in
    # the data generator, not in a fit. 2n points make the product a linear convolution.
    nfft = _next_fast_len(2 * n)
    w_hat = np.fft.rfft(w, nfft) if n > _FEEDBACK_BLOCK else None
    y = np.zeros(n)
    dy = np.zeros(n)
    for start in range(0, n, _FEEDBACK_BLOCK):
        stop = min(start + _FEEDBACK_BLOCK, n)
        block = y[start:stop]
        far = None
        if start:  # Σ_{j<start} w_{k-j} y(j) for every k of the block
            far = np.fft.irfft(np.fft.rfft(y[:start], nfft) * w_hat, nfft)[start:stop]
        for t in range(stop - start):
            k = start + t
            y[k] = step(k, dy)
            near = np.dot(w[: t + 1], block[t::-1])
            dy[k] = near if far is None else near + far[t]
    return y, dy


def _excitation(kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
    check_option(kind, EXCITATIONS, "excitation")
    if kind == "white":
        return rng.standard_normal(n)
    if kind == "steps":
        holds = rng.integers(_STEP_HOLD[0], _STEP_HOLD[1] + 1, size=n // _STEP_HOLD[0] + 1)
        levels = rng.uniform(-1.0, 1.0, size=holds.size)
        return np.repeat(levels, holds)[:n]
    e = rng.standard_normal(n)
    u = np.empty(n)
    u[0] = e[0]  # the stationary distribution, so the record has no start-up transient
    gain = math.sqrt(1.0 - _NOISE_POLE**2)
    for k in range(1, n):
        u[k] = _NOISE_POLE * u[k - 1] + gain * e[k]
    return u


def _measured(
    u: np.ndarray, y0: np.ndarray, noise: float, rng: np.random.Generator
) -> tuple[Tensor, Tensor, Tensor]:
    y = y0 + rng.standard_normal(y0.size) * math.sqrt(noise * float(np.var(y0)))
    return torch.from_numpy(u), torch.from_numpy(y), torch.from_numpy(y0)


def _alpha(alpha: float) -> Tensor:
    return torch.tensor(alpha, dtype=torch.float64)


def _check_length(n: object) -> None:
    if isinstance(n, bool) or not isinstance(n, int) or n < 3:
        raise ValueError(f"n must be an int >= 3, got {n!r}")


def _check_order(alpha: object, name: str = "alpha") -> None:
    # The boundedness argument of the generators needs Σ|w_i| <= 2, which holds for 0 < α <= 1.
    if not (isinstance(alpha, (int, float)) and math.isfinite(alpha) and 0.0 < alpha <= 1.0):
        raise ValueError(f"{name} must lie in (0, 1], got {alpha!r}")


def _check_noise(noise: object) -> None:
    if not (isinstance(noise, (int, float)) and math.isfinite(noise) and noise >= 0):
        raise ValueError(
            f"noise (a fraction of the output variance) must be finite and >= 0, got {noise!r}"
        )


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

    def time_column(self, name: str | None = None) -> int | None:
        """The index of the time axis: a first column named like ``time``, ``t`` or
        ``timestamp`` (any case, with or without a unit: ``time [s]``, ``t_ms``) whose values
        strictly increase, or else the column called ``name`` (the time axis a model recorded)
        wherever it stands, if it strictly increases; ``None`` if there is none. It is not a
        signal: loaders and the command line leave it out of the default inputs."""
        if not self.columns or self.data.shape[0] < 2:
            return None
        candidates = [0] if is_time_name(self.columns[0]) else []
        if name is not None and name in self.columns:
            candidates.append(self.columns.index(name))
        for i in candidates:
            if bool((self.data[1:, i] > self.data[:-1, i]).all()):
                return i
        return None


_TIME_NAME = re.compile(
    r"(t|time|timestamp)(\s*[\[(]\s*[a-zµμ]*\s*[\])]|_(s|ms|us|sec|min|h))?", re.IGNORECASE
)


def is_time_name(name: str) -> bool:
    """Whether a column name reads as a time axis (see :meth:`Table.time_column`)."""
    return _TIME_NAME.fullmatch(name.strip()) is not None


# "name [unit]" or "name (unit)"; a parenthesis needs a space before it ("y(k)" is a name)
_UNIT = re.compile(r"(?:\s*\[\s*([^\[\]]+?)\s*\]|\s+\(\s*([^()]+?)\s*\))\s*$")


def column_unit(name: str) -> str | None:
    """The unit a column name states in trailing brackets: ``"temperature [°C]"`` → ``"°C"``,
    ``"voltage (V)"`` → ``"V"``; ``None`` when it states none."""
    match = _UNIT.search(name)
    return None if match is None else match.group(1) or match.group(2)


def _data_path(path: str | os.PathLike, hint: str = "") -> Path:
    """``path`` if it names something readable: a file, or a FIFO or device (a pipe from
    another program, /dev/stdin) — not only a regular file."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such data file: {path}" + (f". {hint}" if hint else ""))
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory; give the data file inside it")
    return path


def load_table(
    path: str | Path, *, key: str | None = None, signals: Sequence[int | str] | None = None
) -> Table:
    """Read a numeric table from a text/CSV file, a ``.npz`` or (with scipy) a ``.mat`` file.

    Text files: UTF-8, whitespace, comma, semicolon or tab separated, an optional header line of
    column names (quotes around a name are dropped), blank lines and lines starting with ``#`` or
    ``%`` skipped; a gzip-compressed text file (``.gz``) is read as the text inside.
    ``.npz``/``.mat``: the array named ``key``; else the only 2-D numeric array; else the vectors
    (1-D, ``n×1`` or ``1×n`` arrays) as columns named by their variables, in stored order. Scalars
    (a sampling time ``Ts``, a gain) are never columns; if the vectors differ in length, the
    table holds those as long as the variables named in ``signals``.

    Args:
        path: the file.
        key: the array to read inside an archive.
        signals: names of variables that hold signals (say the inputs and the output), which
            decide the table of a workspace ``.mat``/``.npz`` whose vectors differ in length;
            indices and names an archive does not hold are ignored. Text files ignore it.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: a non-numeric or non-finite cell (its line and column are named, counting
            from 1), numbers with a decimal comma, ragged rows, fewer than one row, text that is
            not UTF-8, a spreadsheet or other binary file, a MATLAB v7.3 (HDF5) ``.mat`` file, or
            an archive whose table neither ``key`` nor ``signals`` decides.
        ImportError: a ``.mat`` file without scipy installed.
    """
    path = _data_path(path)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
        data, columns = _from_arrays(arrays, key, signals, path)
    elif suffix == ".mat":
        try:
            from scipy.io import loadmat
        except ImportError:
            raise ImportError(
                f"reading {path} needs scipy: pip install scipy (or the [test] extra)"
            ) from None
        _refuse_mat_v73(path)
        try:
            raw = loadmat(path)
        except NotImplementedError:  # scipy's answer to v7.3 files the header check missed
            raise ValueError(_MAT_V73.format(path=path)) from None
        arrays = {k: v for k, v in raw.items() if not k.startswith("__")}
        data, columns = _from_arrays(arrays, key, signals, path)
    else:
        data, columns, lines = _parse_text(path)
    if data.ndim != 2 or data.shape[0] < 1:
        raise ValueError(f"{path}: expected a table with at least one row, got shape {data.shape}")
    if not np.isfinite(data).all():
        row, col = np.argwhere(~np.isfinite(data))[0]
        # Counted from 1, like every other file error (and an editor's line numbers).
        where = (
            f"line {lines[row]}, column {col + 1}"
            if suffix not in (".npz", ".mat")
            else f"row {row + 1}, column {col + 1} (counting from 1)"
        )
        raise ValueError(
            f"{path}, {where}: non-finite value {data[row, col]}; remove or interpolate it first"
        )
    return Table(torch.from_numpy(np.ascontiguousarray(data, dtype=np.float64)), columns, str(path))


def load_io(
    path: str | Path,
    *,
    inputs: int | str | Sequence[int | str] | None = None,
    output: int | str = -1,
    key: str | None = None,
) -> tuple[Tensor, Tensor]:
    """Input and output columns of a data file as ``(u, y)``.

    Args:
        path: any file :func:`load_table` reads.
        inputs: the input columns (indices or header names, or variables of an archive); one
            name or index alone is a one-column list; default: every column but ``output`` and
            the time axis (:meth:`Table.time_column`).
        output: the output column (default: the last).
        key: the array name inside a ``.npz``/``.mat`` archive.

    Returns:
        ``u`` of shape ``(time, n_inputs)`` and ``y`` of shape ``(time,)``, float64.
    """
    if isinstance(inputs, (str, int)):
        inputs = [inputs]  # a lone "voltage" is one column, not the columns 'v', 'o', ...
    table = load_table(path, key=key, signals=[*(inputs or ()), output])
    out_index = table.index(output)
    y = table.column(out_index)
    if inputs is None:
        time = table.time_column()
        inputs = [i for i in range(table.data.shape[1]) if i not in (out_index, time)]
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
    table = load_table(_data_path(path, DAISY_ROBOT_ARM_HINT))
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
    arrays: dict[str, np.ndarray],
    key: str | None,
    signals: Sequence[int | str] | None,
    path: Path,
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
    vectors = {
        k: v.reshape(-1)
        for k, v in numeric.items()
        if (v.ndim == 1 or (v.ndim == 2 and min(v.shape) == 1)) and v.size > 1
    }
    lengths = {v.size for k, v in vectors.items() if k in (signals or ())}
    if not lengths and not two_d:
        lengths = {v.size for v in vectors.values()}
    if len(lengths) == 1:
        n = lengths.pop()
        chosen = {k: v for k, v in vectors.items() if v.size == n}
        return np.stack(list(chosen.values()), axis=1).astype(np.float64), list(chosen)
    held = ", ".join(f"{k} {tuple(np.shape(v))}" for k, v in arrays.items())
    raise ValueError(
        f"{path}: cannot tell which arrays hold the data (it holds {held}); name the signals "
        "(signals=[...]; on the command line --inputs/--output) or the one array (key=NAME, "
        "--key)"
    )


def _parse_text(path: Path) -> tuple[np.ndarray, list[str], list[int]]:
    """The rows, the header names and each row's line number (from 1) of a text table."""
    rows: list[list[float]] = []
    lines: list[int] = []
    columns: list[str] = []
    sep: str | None = None
    for lineno, line in enumerate(_read_text(path).split("\n"), start=1):
        text = line.strip()
        if not text or text[0] in "#%":
            continue
        if sep is None:
            # ";" and tab before ",": with them a comma is a decimal comma, not a separator.
            sep = next((s for s in (";", "\t", ",") if s in text), "")
        cells = [_unquote(c) for c in (text.split(sep) if sep else text.split())]
        try:
            values = [float(c) for c in cells]
        except ValueError:
            if _decimal_comma(text):
                raise ValueError(
                    f"{path}, line {lineno}: {_shorten(text)!r} reads as numbers with a comma as "
                    "the decimal separator; torchfuzzy reads a point (1.5, not 1,5): save the "
                    "file with '.' as the decimal separator, or replace ',' by '.'"
                ) from None
            if not rows and not columns:
                columns = cells  # a header line
                continue
            bad = next(i for i, c in enumerate(cells) if not _is_float(c))
            raise ValueError(
                f"{path}, line {lineno}, column {bad + 1}: {cells[bad]!r} is not a number"
            ) from None
        width = len(columns) or (len(rows[0]) if rows else len(values))
        if len(values) != width:
            raise ValueError(f"{path}, line {lineno}: expected {width} values, got {len(values)}")
        rows.append(values)
        lines.append(lineno)
    if not rows:
        raise ValueError(f"{path}: no numeric rows found")
    return np.asarray(rows, dtype=np.float64), columns, lines


_SUPPORTED = "text/CSV (optionally .gz), .npz or .mat"
_SPREADSHEETS = (".xlsx", ".xlsm", ".xls", ".ods")
_MAT_V73 = (
    "{path} is a MATLAB v7.3 (HDF5) MAT-file, which scipy cannot read: in MATLAB save it again "
    "in the v7 format (save(filename, variables..., '-v7')), or export the data to CSV or .npz"
)


def _refuse_mat_v73(path: Path) -> None:
    with path.open("rb") as f:
        header = f.read(128)
    if b"MATLAB 7.3 MAT-file" in header:
        raise ValueError(_MAT_V73.format(path=path))


def _read_text(path: Path) -> str:
    """The file's text: gzip unpacked, binary formats refused by name, UTF-8 required."""
    raw = path.read_bytes()
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError, zlib.error) as e:
            raise ValueError(
                f"{path}: a damaged gzip file ({e}); unpack it again or re-download it"
            ) from None
    if path.suffix.lower() in _SPREADSHEETS or raw[:4] == b"PK\x03\x04":
        raise ValueError(
            f"{path}: a spreadsheet or ZIP archive is not a supported data format ({_SUPPORTED}); "
            "export the sheet as CSV (or save the arrays with numpy.savez)"
        )
    head = raw[:8192]
    if b"\x00" in head or sum(b < 32 and b not in b"\t\n\r\f\v" for b in head) > len(head) // 100:
        raise ValueError(
            f"{path}: a binary file, not a supported data format ({_SUPPORTED}); "
            "export the data as text/CSV or .npz"
        )
    try:
        text = raw.decode("utf-8-sig")  # a BOM (Excel's "CSV UTF-8") is not part of a name
    except UnicodeDecodeError as e:
        lineno = raw.count(b"\n", 0, e.start) + 1
        raise ValueError(
            f"{path}, line {lineno}: byte 0x{raw[e.start]:02x} is not UTF-8 text (another "
            "encoding, such as Latin-1 or Windows-1252?); save the file as UTF-8"
        ) from None
    # Lines end at \n, \r\n or \r as when reading in text mode (str.splitlines would also
    # break at \f, \v and U+2028 and shift the line numbers).
    return text.replace("\r\n", "\n").replace("\r", "\n")


def _unquote(cell: str) -> str:
    cell = cell.strip()
    if len(cell) >= 2 and cell[0] == cell[-1] and cell[0] in "\"'":
        return cell[1:-1].strip()
    return cell


_DECIMAL_COMMA = re.compile(r"\d,\d")


def _decimal_comma(text: str) -> bool:
    """Whether a line reads as numbers once its commas are decimal points (1,5;2,3 or 1,5 2,3)."""
    if not _DECIMAL_COMMA.search(text):
        return False
    text = text.replace(",", ".")
    sep = next((s for s in (";", "\t") if s in text), None)
    cells = [_unquote(c) for c in (text.split(sep) if sep else text.split())]
    return bool(cells) and all(_is_float(c) for c in cells)


def _shorten(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
