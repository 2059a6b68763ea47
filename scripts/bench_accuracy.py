"""Accuracy against peers (issue 10 item 7, issue 11 item 5), under SPEC §5.3's protocol.

Cases: every ``*.txt`` recording of the DaISy folder, the academic example (seeds 1-5, with the
u² term inside Δ^α as the SPEC reads it and outside it, ``academic_outside_s*``), and
known-truth fractional systems over ``--seeds``: a Hammerstein with tanh(2u), α = 0.3 and
random-level steps; a Hammerstein with an asymmetric saturation, α = 0.8 and filtered noise; a
NARX with α = 0.5 and filtered noise (``torchfuzzy.fractional_hammerstein``/``fractional_narx``,
output noise 1 % of the output variance).

Methods:
    arx          ARX order search (numpy lstsq): na, nb in 1..10, delay 1, with/without a constant
    frols_deg1/2 sysidentpy FROLS polynomial NARX of degree 1 / 2, ylag, xlag in 1..4, AIC term
                 selection, batch least squares (see frols_fitter), sysidentpy's defaults
                 otherwise
    n4sid        nfoursid N4SID on mean-removed data, order 1..10, block rows 10 or 20; initial
                 state by least squares on the last 50 measured samples before the free run
    fuzzy        torchfuzzy.identify with its defaults, whatever they are when this runs
    fuzzy_1rule  identify(..., rules=1): the one-rule fractional ARX of the same orders
    fuzzy_plain  identify(..., input_features="none", output_products=False,
                 input_products=False): the defaults with the paper's φ and linear consequents,
                 without the input features before Δ^α and the output and input products that
                 the default keeps only where the held-out free run says they help (issue 11);
                 its fit time is their baseline
    fuzzy_refit  identify(..., refit=True): the defaults, then α, widths and θ refined on the
                 free-run error of every training row (the output-error estimate, opt-in:
                 nothing held out judges it)
    fuzzy_separate  identify(..., separate_orders=True): the defaults, then an order for the
                 output and one per input, kept where the held-out free run falls by 2 %
                 (a row's ``orders`` where kept; ``alpha`` is then the output's)
    fuzzy_orders identify(..., na=2, nb=2, nk=1): the defaults given a known system's own
                 orders and delay (``TRUE_ORDERS``; basis, products, constant and rules still
                 chosen), skipped on the recordings: what α̂ and the fit are once the order
                 search is not to blame, beside the default's

Protocol (the same for every method): the first half trains, the second half tests (the middle
row goes to the test half); a peer's choices are made on the training part alone (fit on its
first 75 %, free-run the last 25 % from the measured past, keep the lowest RMSE, refit on the
whole training part); the test free run starts at the split with the measured training data as
history and is scored by fit % and RMSE over every test sample; it has diverged when ŷ is
non-finite or |ŷ - c| > 100 r, c and r the centre and half-width of the training output range.
For the known systems (the academic example and the suite) every row is also scored against the
noise-free output (``fit_noise_free``), and each case gives its noise ceiling: the fit % of the
noise-free output itself against the measured test part, which no model can be expected to beat
(with output noise of 1 % of the variance it is about 90 %). A fuzzy row gives α̂'s standard error
on the training part (``alpha_se``, ``alpha_ci95``) and, for a known system, whether the 95 %
interval holds the true order (``true_alpha_in_ci95``).
The peers (the ``bench`` extra) are skipped, with a row that says so, when not installed.
Everything runs on one thread (see THREADS), after a warm-up run of every method on a short
known system (``warm_up``; its seconds in ``meta``), so that no case's fit time carries what the
process pays once.

    python scripts/bench_accuracy.py [--data DIR] [--out runs/bench_accuracy] [--only NAME ...]
        [--methods NAME ...] [--seeds 1 2 3] [--repeat N] [--n N] [--quick]

Fit times: one run's time on a shared machine drifts by 2x between runs minutes apart. With
``--repeat N`` every method of a case is run N times, in rounds (each round runs every method
once, so drift falls on all of them alike); a row's ``fit_seconds`` is then the median of its
runs (all in ``fit_seconds_runs``), its scores are the first run's, and ``repeats_agree`` says
whether every run gave the same test output. Each case's summary gives
``features_time_ratio``: the default's median fit time (input features compared) over
fuzzy_plain's (issue 11's "fit time <= 2x").

``--n N`` sets the length of every synthetic case (1000 by default, half for training): the
known-truth α is recovered only as precisely as the record allows, and a consistent estimator's
α̂ closes on it as N grows.

Writes OUT/results.json (strict JSON) and OUT/results.md (the table printed on stdout).
"""

from __future__ import annotations

import os

# One thread for every method. The problems are small (a 711 x 120 QR at most), threads buy
# nothing there, and on a shared 2-core machine two OpenBLAS or torch threads contend: that QR
# took 0.2-2 s with two threads and 0.01 s with one, identify on the robot arm 2-4x longer.
# OpenBLAS reads this when numpy is first imported, so it must come before the imports (and only
# when run as a script: an importer's numpy is loaded already).
THREADS = 1
if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", str(THREADS))

import argparse  # noqa: E402
import fnmatch  # noqa: E402
import importlib.metadata  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import shlex  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Callable, Iterable, Sequence  # noqa: E402
from datetime import datetime, timezone  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, NamedTuple  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

import torchfuzzy  # noqa: E402
from torchfuzzy.experiment import QUICK_SETTINGS, finite_json  # noqa: E402

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "daisy"

# (input columns, output column) of each recording, from the .md beside it.
DAISY_COLUMNS: dict[str, tuple[tuple[int, ...], int]] = {
    "robot_arm": ((0,), 1),  # torque -> acceleration
    "heating_system": ((0,), 1),  # lamp voltage -> plate temperature
    "thermic_res_wall": ((0, 1), 2),  # internal, external temperature -> heat flow
    "flutter": ((0,), 1),
    "pH": ((0, 1), 2),  # acid, base flow -> pH
}
METHODS = ("arx", "frols_deg1", "frols_deg2", "n4sid", "fuzzy", "fuzzy_1rule", "fuzzy_plain",
           "fuzzy_refit", "fuzzy_separate", "fuzzy_orders")
# The orders and delay of every known system of the benchmark: the academic example (both
# readings), the Hammerstein and the NARX generators all use Δ^α y(k-1), Δ^α y(k-2) and the
# input's lags 1 and 2 (their docstrings' equations).
TRUE_ORDERS = {"na": 2, "nb": 2, "nk": 1}
# fuzzy_plain: the paper's φ (no input features) and linear consequents (no products)
PLAIN = {"input_features": "none", "output_products": False, "input_products": False}
ACADEMIC_SEEDS = (1, 2, 3, 4, 5)
SEEDS = (1, 2, 3)  # of the known-truth suite, unless --seeds says otherwise
PEER_PACKAGES = {"frols_deg1": "sysidentpy", "frols_deg2": "sysidentpy", "n4sid": "nfoursid"}
DIVERGENCE_FACTOR = 100.0
HOLDOUT = 0.25
N4SID_WINDOW = 50

# Search grids of the protocol; --quick shrinks them for the smoke test.
FULL = {"arx_orders": range(1, 11), "frols_lags": range(1, 5), "n4sid_orders": range(1, 11),
        "n4sid_block_rows": (10, 20), "synthetic_n": 1000, "fuzzy": {}}
# --n below this is refused: records that short say nothing of how α̂ converges (at 40 samples
# the steps input of the tanh Hammerstein is constant on its 20 training samples; shorter
# records fail case by case, each failure a row that says why).
MIN_SYNTHETIC_N = 100
QUICK = {"arx_orders": range(1, 4), "frols_lags": range(1, 3), "n4sid_orders": range(1, 4),
         "n4sid_block_rows": (5,), "synthetic_n": 240, "fuzzy": QUICK_SETTINGS}

Simulator = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


class Case(NamedTuple):
    name: str
    kind: str  # "recording", "academic" or "synthetic"
    u: np.ndarray  # (time, n_inputs)
    y: np.ndarray  # (time,)
    info: dict[str, Any]
    y0: np.ndarray | None = None  # the noise-free output, where the system is known


# ---------------------------------------------------------------------------------------------
# Cases


def recording_cases(folder: Path) -> list[Case]:
    """Every ``*.txt`` of the DaISy folder, known ones in SPEC §5.3's order."""
    files = sorted(folder.glob("*.txt"), key=lambda p: (
        list(DAISY_COLUMNS).index(p.stem) if p.stem in DAISY_COLUMNS else len(DAISY_COLUMNS),
        p.stem))
    cases = []
    for path in files:
        info: dict[str, Any] = {"file": path.name}
        if path.stem in DAISY_COLUMNS:
            inputs, output = DAISY_COLUMNS[path.stem]
            u, y = torchfuzzy.load_io(path, inputs=list(inputs), output=output)
        else:  # a recording this table does not know: the loader's default, and say so
            u, y = torchfuzzy.load_io(path)
            info["columns"] = "guessed: last column out, the others in (no DAISY_COLUMNS entry)"
        cases.append(Case(path.stem, "recording", u.numpy(), y.numpy(), info))
    return cases


def selected_recordings(folder: Path, only: Sequence[str] | None, study: str) -> list[Case]:
    """The recordings of ``folder`` whose names match a glob of ``only`` (all without it), for
    a study of recordings alone: an empty selection exits, saying why."""
    cases = recording_cases(folder) if folder.is_dir() else []
    if not cases:
        raise SystemExit(f"no recordings in {folder}: {study} needs the DaISy folder")
    if only:
        cases = matching(cases, only)
        if not cases:
            raise SystemExit(f"--only {' '.join(only)} matches no recording")
    return cases


def matching(cases: list[Case], only: Sequence[str]) -> list[Case]:
    """The cases whose names match a glob of ``only``, in their order."""
    return [c for c in cases if any(fnmatch.fnmatchcase(c.name, p) for p in only)]


def benchmark_cases(folder: Path, seeds: Sequence[int], n: int) -> list[Case]:
    """Every case of the benchmark: the recordings of ``folder`` (where it is a folder), then
    the synthetic ones (:func:`synthetic_cases`) of ``n`` samples."""
    return (recording_cases(folder) if folder.is_dir() else []) + synthetic_cases(seeds, n)


def recordings_parser(doc: str, out: str) -> argparse.ArgumentParser:
    """The arguments of a study of the recordings alone: ``--data``, ``--only``, ``--out``."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA,
                        help=f"folder of DaISy recordings (default {DEFAULT_DATA})")
    parser.add_argument("--only", nargs="+", metavar="NAME", help="recordings, by name or glob")
    parser.add_argument("--out", type=Path, default=Path(out))
    return parser


def synthetic_cases(seeds: Sequence[int], n: int) -> list[Case]:
    """The academic example (``ACADEMIC_SEEDS``) and the known-truth suite over ``seeds``."""
    cases = []
    for square in ("inside", "outside"):  # Δ^α[u²] (SPEC §5.1) and (Δ^α u)² (issue 11)
        for seed in ACADEMIC_SEEDS:
            u, y, y0 = torchfuzzy.academic_example(1000, seed=seed, square=square)
            name = f"academic_s{seed}" if square == "inside" else f"academic_outside_s{seed}"
            cases.append(Case(name, "academic", u.numpy()[:, None], y.numpy(),
                              {"true_alpha": 0.6, "seed": seed, "n": 1000, "square": square,
                               "true_orders": TRUE_ORDERS}, y0.numpy()))
    suite = [
        ("hammerstein_tanh_a0.3_steps", torchfuzzy.fractional_hammerstein,
         {"alpha": 0.3, "nonlinearity": "tanh", "excitation": "steps"}),
        ("hammerstein_sat_a0.8_noise", torchfuzzy.fractional_hammerstein,
         {"alpha": 0.8, "nonlinearity": "saturation", "excitation": "filtered_noise"}),
        ("narx_a0.5_noise", torchfuzzy.fractional_narx,
         {"alpha": 0.5, "excitation": "filtered_noise"}),
    ]
    for seed in seeds:
        for name, make, kwargs in suite:
            u, y, y0 = make(n, **kwargs, noise=0.01, seed=seed)
            info = {"generator": make.__name__, **kwargs, "noise": 0.01, "seed": seed, "n": n,
                    "true_alpha": kwargs["alpha"], "true_orders": TRUE_ORDERS}
            cases.append(Case(f"{name}_s{seed}", "synthetic", u.numpy()[:, None], y.numpy(), info,
                              y0.numpy()))
    return cases


# ---------------------------------------------------------------------------------------------
# The protocol


def split_half(n: int) -> int:
    """Training length: the first half; the middle row of an odd count goes to the test half."""
    return n // 2


def out_of_bounds(y_hat: np.ndarray, y_train: np.ndarray) -> np.ndarray:
    """Per sample, SPEC §5.3's divergence: ŷ non-finite or |ŷ - c| > 100 r, c and r the centre
    and half-width of the training output range."""
    lo, hi = float(np.min(y_train)), float(np.max(y_train))
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(y_hat) | (np.abs(y_hat - 0.5 * (lo + hi))
                                      > DIVERGENCE_FACTOR * 0.5 * (hi - lo))


def diverged(y_hat: np.ndarray, y_train: np.ndarray) -> bool:
    return bool(out_of_bounds(y_hat, y_train).any())


def scores(y: np.ndarray, y_hat: np.ndarray) -> tuple[float, float]:
    """(fit %, RMSE) with the library's own metrics."""
    yt, yh = torch.from_numpy(np.asarray(y, float)), torch.from_numpy(np.asarray(y_hat, float))
    return float(torchfuzzy.fit_percent(yt, yh)), float(torchfuzzy.rmse(yt, yh))


def select_and_fit(
    u: np.ndarray, y: np.ndarray, candidates: Iterable[Any],
    fit: Callable[[np.ndarray, np.ndarray, Any], Simulator],
) -> tuple[Simulator, dict[str, Any]]:
    """Choose a candidate on the training part only, then refit it on the whole of it.

    Each candidate is fitted on the first 75 % and free-run over the last 25 % from the measured
    past; the lowest held-out RMSE wins. A candidate that raises or diverges there loses.
    """
    n_fit = round(len(y) * (1.0 - HOLDOUT))
    best, best_rmse, tried, n_div, errors = None, math.inf, 0, 0, []
    for cand in candidates:
        tried += 1
        try:
            y_hat = fit(u[:n_fit], y[:n_fit], cand)(u[:n_fit], y[:n_fit], u[n_fit:])
        except Exception as err:  # a peer's failure on one candidate is that candidate's loss
            errors.append(f"{cand}: {type(err).__name__}: {err}")
            continue
        if diverged(y_hat, y[:n_fit]):
            n_div += 1
            continue
        r = scores(y[n_fit:], y_hat)[1]
        if r < best_rmse:
            best, best_rmse = cand, r
    info = {"candidates": tried, "candidates_diverged": n_div, "candidates_failed": len(errors)}
    if best is None:
        first = f"; first error: {errors[0]}" if errors else ""
        raise RuntimeError(f"no candidate ran on the held-out tail without diverging{first}")
    return fit(u, y, best), {**info, "choice": best, "holdout_rmse": best_rmse}


# ---------------------------------------------------------------------------------------------
# Peer (a): ARX order search


def arx_fit(u: np.ndarray, y: np.ndarray, cand: dict[str, Any]) -> Simulator:
    """y(k) = Σ_i a_i y(k-i) + Σ_j Σ_i b_ji u_j(k-nk-i) [+ c], i from 0, by lstsq; the delay
    nk is ``cand.get("nk", 1)`` (the peer's search keeps 1)."""
    na, nb, const, nk = cand["na"], cand["nb"], cand["constant"], cand.get("nk", 1)
    m = max(na, nk + nb - 1)
    X = _arx_rows(u, y, na, nb, const, nk)[m:]
    theta = np.linalg.lstsq(X, y[m:], rcond=None)[0]

    def simulate(u_hist: np.ndarray, y_hist: np.ndarray, u_fut: np.ndarray) -> np.ndarray:
        T0, H = len(y_hist), len(u_fut)
        uu = np.concatenate([u_hist, u_fut])
        # The input part of every row is known in advance; only the output lags are recursive.
        known = _arx_rows(uu, np.zeros(T0 + H), na, nb, const, nk) @ theta
        a = theta[:na]
        yy = np.concatenate([y_hist, np.zeros(H)])
        with np.errstate(all="ignore"):
            for k in range(T0, T0 + H):
                yy[k] = known[k] + a @ yy[k - na : k][::-1]
                if not math.isfinite(yy[k]):
                    yy[k + 1 :] = np.nan
                    break
        return yy[T0:]

    return simulate


def _arx_rows(u: np.ndarray, y: np.ndarray, na: int, nb: int, const: bool,
              nk: int = 1) -> np.ndarray:
    """Regressor rows [y(k-1..k-na), u_j(k-nk..k-nk-nb+1)..., 1], zero before the first
    sample."""
    cols = [_lag(y, i) for i in range(1, na + 1)]
    cols += [_lag(u[:, j], nk + i) for j in range(u.shape[1]) for i in range(nb)]
    if const:
        cols.append(np.ones(len(y)))
    return np.stack(cols, axis=1)


def _lag(x: np.ndarray, i: int) -> np.ndarray:
    return x.copy() if i == 0 else np.concatenate([np.zeros(i), x[:-i]])


def arx_candidates(orders: Iterable[int]) -> list[dict[str, Any]]:
    orders = list(orders)
    return [{"na": na, "nb": nb, "constant": c}
            for c in (False, True) for na in orders for nb in orders]


# ---------------------------------------------------------------------------------------------
# Peer (b): sysidentpy FROLS polynomial NARX


def frols_fitter(degree: int) -> Callable[[np.ndarray, np.ndarray, dict[str, Any]], Simulator]:
    """FROLS with batch least squares, the estimator SPEC §5.3's figures were measured with.

    sysidentpy 0.9.0's docstring gives ``"least_squares"`` as the default estimator, but its
    signature's default is ``RecursiveLeastSquares(lam=0.98)``, an online estimator with a
    forgetting factor whose θ follows the last ~50 samples; with it the robot arm scores 11 %
    instead of 43.5 %. Everything else is sysidentpy's default (AIC, n_info_values=15, NARMAX).
    """
    from sysidentpy.basis_function import Polynomial
    from sysidentpy.model_structure_selection import FROLS
    from sysidentpy.parameter_estimation import LeastSquares

    def fit(u: np.ndarray, y: np.ndarray, cand: dict[str, Any]) -> Simulator:
        ylag, xlag = cand["ylag"], cand["xlag"]
        # A multi-input model takes one lag list per input.
        xl: int | list[list[int]] = (
            xlag if u.shape[1] == 1 else [list(range(1, xlag + 1))] * u.shape[1]
        )
        model = FROLS(ylag=ylag, xlag=xl, basis_function=Polynomial(degree=degree),
                      estimator=LeastSquares())
        model.fit(X=u, y=y[:, None])

        def simulate(u_hist: np.ndarray, y_hist: np.ndarray, u_fut: np.ndarray) -> np.ndarray:
            m = int(model.max_lag)
            # Free run (steps_ahead=None) starts from the first max_lag rows of y, the measured
            # history; the rows after them are NaN so that any use of them would show.
            y_in = np.concatenate([y_hist[-m:], np.full(len(u_fut), np.nan)])[:, None]
            with np.errstate(all="ignore"):
                out = model.predict(X=np.concatenate([u_hist[-m:], u_fut]), y=y_in)
            return np.asarray(out, dtype=float)[m:, 0]

        return simulate

    return fit


def frols_candidates(lags: Iterable[int]) -> list[dict[str, Any]]:
    lags = list(lags)
    return [{"ylag": ylag, "xlag": xlag} for ylag in lags for xlag in lags]


# ---------------------------------------------------------------------------------------------
# Peer (c): nfoursid N4SID


def n4sid_fit(u: np.ndarray, y: np.ndarray, cand: dict[str, Any]) -> Simulator:
    import pandas as pd
    from nfoursid.nfoursid import NFourSID

    block_rows, order = cand["block_rows"], cand["order"]
    u_mean, y_mean = u.mean(axis=0), y.mean()
    names = [f"u{j}" for j in range(u.shape[1])]
    frame = pd.DataFrame(np.column_stack([u - u_mean, y - y_mean]), columns=[*names, "y"])
    sid = NFourSID(frame, output_columns=["y"], input_columns=names, num_block_rows=block_rows)
    sid.subspace_identification()
    ss, _ = sid.system_identification(rank=order)
    A, B, C, D = ss.a, ss.b, ss.c, ss.d

    def simulate(u_hist: np.ndarray, y_hist: np.ndarray, u_fut: np.ndarray) -> np.ndarray:
        uw, yw = u_hist[-N4SID_WINDOW:] - u_mean, y_hist[-N4SID_WINDOW:] - y_mean
        with np.errstate(all="ignore"):
            # x0 at the window's start by least squares: yw = Obs x0 + (zero-state response).
            obs = np.zeros((len(yw), order))
            Ak = np.eye(order)
            for j in range(len(yw)):
                obs[j] = (C @ Ak)[0]
                Ak = A @ Ak
            zero_state = _state_space_run(A, B, C, D, np.zeros(order), uw)[0]
            x0 = np.linalg.lstsq(obs, yw - zero_state, rcond=None)[0]
            _, x = _state_space_run(A, B, C, D, x0, uw)
            y_hat, _ = _state_space_run(A, B, C, D, x, u_fut - u_mean)
        return y_hat + y_mean

    return simulate


def _state_space_run(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, x: np.ndarray,
                     u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outputs y(k) = C x(k) + D u(k) over ``u`` and the state after it."""
    out = np.full(len(u), np.nan)
    c, d = C[0], D[0]
    for k in range(len(u)):
        out[k] = c @ x + d @ u[k]
        if not math.isfinite(out[k]):
            break
        x = A @ x + B @ u[k]
    return out, x


def n4sid_candidates(block_rows: Iterable[int], orders: Iterable[int]) -> list[dict[str, Any]]:
    return [{"block_rows": i, "order": n} for i in block_rows for n in orders if n <= i]


# ---------------------------------------------------------------------------------------------
# The fuzzy model


def run_fuzzy(
    u_train: np.ndarray, y_train: np.ndarray, u_test: np.ndarray, **settings: Any
) -> dict[str, Any]:
    """identify with its defaults, then the test free run from the measured training data.

    identify makes its own choices on the training part (its held-out tail), so the protocol
    adds nothing; ``settings`` is empty in the benchmark (``rules=1`` for the one-rule row, tiny
    iteration counts under --quick). ``progress=False`` only hides the bar.
    """
    u_tr, y_tr = torch.from_numpy(u_train), torch.from_numpy(y_train)
    t0 = time.perf_counter()
    model, history = torchfuzzy.identify(u_tr, y_tr, progress=False, **settings)
    seconds = time.perf_counter() - t0
    spread = history.alpha_uncertainty or {}  # α's standard error on the training part
    row: dict[str, Any] = {"fit_seconds": seconds, "alpha": float(model.output_alpha.detach()),
                           "alpha_se": spread.get("se"), "alpha_ci95": spread.get("ci95"),
                           "rules": model.n_rules, "choice": {"na": model.na, "nb": model.nb,
                                                          "nk": model.nk}}
    if model.features is not None:
        row["choice"]["features"] = model.features.basis
        if model.features.basis == "partition":  # feature_sets="auto" chose the count
            row["choice"]["sets"] = model.features.sets
    if model.separate_orders:  # separate_orders=True kept them: α is α_y, here every order
        row["orders"], row["orders_se"] = model.alpha.detach().tolist(), spread.get("orders_se")
    if model.bias:  # a constant term in every rule (bias="auto" kept one)
        row["choice"]["constant"] = True
    if model.output_products:  # output_products="auto" kept them
        row["choice"]["products"] = True
    if model.input_products:  # input_products="auto" kept them
        row["choice"]["input_products"] = True
    if model.n_antecedents < model.n_lagged:  # antecedent="auto" kept other than all of φ
        row["choice"]["antecedent"] = ",".join(model.regressor_names[i] for i in model.antecedent)
    try:
        with torch.no_grad():
            y_hat = model.simulate(torch.from_numpy(u_test), y_init=y_tr, u_init=u_tr)
        row["y_hat"] = y_hat[0, :, 0].numpy()
    except torchfuzzy.SimulationDivergedError as err:
        row["diverged_at"] = err.step
    return row


# ---------------------------------------------------------------------------------------------
# Running one case


def run_peer(u_tr: np.ndarray, y_tr: np.ndarray, u_te: np.ndarray, candidates: list[Any],
             fit: Callable[..., Simulator]) -> dict[str, Any]:
    """A peer's choice on the training part, timed, and its test free run from the split."""
    t0 = time.perf_counter()
    simulate, info = select_and_fit(u_tr, y_tr, candidates, fit)
    seconds = time.perf_counter() - t0
    return {**info, "fit_seconds": seconds, "y_hat": simulate(u_tr, y_tr, u_te)}


def run_method(method: str, case: Case, grid: dict[str, Any]) -> dict[str, Any]:
    """One row: the method's test free run scored, or why there is none."""
    n_train = split_half(len(case.y))
    u_tr, u_te, y_tr, y_te = case.u[:n_train], case.u[n_train:], case.y[:n_train], case.y[n_train:]
    row: dict[str, Any] = {"method": method}
    package = PEER_PACKAGES.get(method)
    if package is not None and not _installed(package):
        return {**row, "status": "skipped", "reason": f"{package} is not installed "
                "(pip install 'torchfuzzy-fractional[bench]')"}
    orders = case.info.get("true_orders")
    if method == "fuzzy_orders" and orders is None:
        return {**row, "status": "skipped", "reason": "no known orders (a recording)"}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            if method == "arx":
                out = run_peer(u_tr, y_tr, u_te, arx_candidates(grid["arx_orders"]), arx_fit)
            elif method.startswith("frols_deg"):
                out = run_peer(u_tr, y_tr, u_te, frols_candidates(grid["frols_lags"]),
                               frols_fitter(int(method[-1])))
            elif method == "n4sid":
                out = run_peer(u_tr, y_tr, u_te,
                               n4sid_candidates(grid["n4sid_block_rows"], grid["n4sid_orders"]),
                               n4sid_fit)
            elif method == "fuzzy":
                out = run_fuzzy(u_tr, y_tr, u_te, **grid["fuzzy"])
            elif method == "fuzzy_plain":
                out = run_fuzzy(u_tr, y_tr, u_te, **{**grid["fuzzy"], **PLAIN})
            elif method == "fuzzy_refit":
                out = run_fuzzy(u_tr, y_tr, u_te, **{**grid["fuzzy"], "refit": True})
            elif method == "fuzzy_separate":
                out = run_fuzzy(u_tr, y_tr, u_te, **{**grid["fuzzy"], "separate_orders": True})
            elif method == "fuzzy_orders":
                out = run_fuzzy(u_tr, y_tr, u_te, **{**grid["fuzzy"], **orders})
            else:
                out = run_fuzzy(u_tr, y_tr, u_te, **{**grid["fuzzy"], "rules": 1})
        except Exception as err:  # one method's failure is its row, never the whole benchmark
            row.update(status="error", reason=f"{type(err).__name__}: {err}"[:500])
            out = None
    messages = sorted({f"{w.category.__name__}: {w.message}"[:200] for w in caught})
    if messages:
        row["warnings"] = messages[:5]
    if out is None:
        return row
    y_hat = out.pop("y_hat", None)
    row.update(out)
    if y_hat is None or diverged(y_hat, y_tr):
        step = row.get("diverged_at")
        if step is None and y_hat is not None:
            step = int(np.argmax(out_of_bounds(y_hat, y_tr)))
        row.update(status="diverged", diverged=True, diverged_at=step, fit=None, rmse=None,
                   reason=f"test free run diverged at step {step}")
    else:
        fit, rmse = scores(y_te, y_hat)
        row.update(status="ok", diverged=False, fit=fit, rmse=rmse)
        if case.y0 is not None:  # a known system: also against its noise-free output
            row["fit_noise_free"], row["rmse_noise_free"] = scores(case.y0[n_train:], y_hat)
    true_alpha, interval = case.info.get("true_alpha"), row.get("alpha_ci95")
    if true_alpha is not None and interval is not None:  # does α̂ ± 1.96 se hold the truth?
        row["true_alpha_in_ci95"] = bool(interval[0] <= true_alpha <= interval[1])
    return row


def warm_up(methods: Sequence[str]) -> float:
    """Run every method once on a short known system under the quick grid, unscored, and return
    the seconds it took: what a process pays once (imports that torch and the peers make on
    first use: torch.func's Jacobians pull in sympy, about 2 s) then counts against no case, so
    a case's fit time does not depend on whether it runs first."""
    t0 = time.perf_counter()
    u, y, y0 = torchfuzzy.fractional_hammerstein(QUICK["synthetic_n"], alpha=0.5, seed=0)
    case = Case("warm_up", "synthetic", u.numpy()[:, None], y.numpy(), {}, y0.numpy())
    for method in methods:
        run_method(method, case, QUICK)
    return time.perf_counter() - t0


def merge_repeats(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One row from a method's repeated runs of a case: the first run's scores, the median
    fit time, every run's time, and whether the runs agree (same status and test scores)."""
    row = dict(runs[0])
    if len(runs) == 1:
        return row
    times = [r.get("fit_seconds") for r in runs]
    if all(t is not None for t in times):
        row["fit_seconds"] = statistics.median(times)
        row["fit_seconds_runs"] = times
    same = ("status", "fit", "rmse", "alpha", "rules")
    row["repeats_agree"] = all(all(r.get(k) == runs[0].get(k) for k in same) for r in runs)
    return row


def noise_ceiling(case: Case) -> float | None:
    """The test fit % of the noise-free output itself against the measured one: what the true
    system scores, and so the most any model can be expected to (``None`` for a recording)."""
    if case.y0 is None:
        return None
    n_train = split_half(len(case.y))
    return scores(case.y[n_train:], case.y0[n_train:])[0]


def _installed(package: str) -> bool:
    try:
        __import__(package)
    except ImportError:
        return False
    return True


# ---------------------------------------------------------------------------------------------
# Report


def _num(x: Any, fmt: str) -> str:
    return "—" if x is None else format(x, fmt)


def markdown(cases: list[dict[str, Any]]) -> str:
    lines = ["| case | method | test fit % | test RMSE | fit % vs y0 | diverged | α̂ | rules | "
             "fit s | choice |",
             "|---|---|---:|---:|---:|---|---:|---:|---:|---|"]
    for case in cases:
        for row in case["methods"]:
            status = row["status"]
            div = {"ok": "no", "diverged": f"yes (step {row.get('diverged_at')})"}.get(status, "—")
            note = row.get("reason") if status in ("error", "skipped") else _choice(row)
            lines.append(
                f"| {case['name']} | {row['method']} | {_num(row.get('fit'), '.1f')} | "
                f"{_num(row.get('rmse'), '.4g')} | {_num(row.get('fit_noise_free'), '.1f')} | "
                f"{div} | {_alpha(row)} | "
                f"{_num(row.get('rules'), 'd')} | {_num(row.get('fit_seconds'), '.2f')} | "
                f"{note} |")
    lines += ["", "| case | best peer | its fit % | fuzzy fit % | fuzzy beats it | "
              "noise ceiling % | features / none fit time |", "|---|---|---:|---:|---|---:|---:|"]
    for case in cases:
        s = case["summary"]
        lines.append(f"| {case['name']} | {s['best_peer'] or '—'} | "
                     f"{_num(s['best_peer_fit'], '.1f')} | {_num(s['fuzzy_fit'], '.1f')} | "
                     f"{s['fuzzy_beats_best_peer']} | {_num(s.get('noise_ceiling_fit'), '.1f')} | "
                     f"{_num(s.get('features_time_ratio'), '.2f')} |")
    lines += ["", "fit % vs y0: the test free run scored against the noise-free output of a known "
              "system. α̂ ± its standard error on the training part (history.alpha_uncertainty; "
              "a noise figure, blind to a structure that is wrong). Noise ceiling: the "
              "noise-free output's own fit % against the measured "
              "one (the true system's score). fit s: with --repeat, the median of the runs; "
              "features / none: the fuzzy row's fit time over the fuzzy_plain row's."]
    return "\n".join(lines)


def _alpha(row: dict[str, Any]) -> str:
    """α̂, with its standard error where the fit gave one."""
    text = _num(row.get("alpha"), ".3f")
    return text if row.get("alpha_se") is None else f"{text} ± {row['alpha_se']:.3f}"


def _choice(row: dict[str, Any]) -> str:
    choice = row.get("choice")
    if choice is None:
        return ""
    text = " ".join(f"{k}={v}" for k, v in choice.items())
    if "candidates" in row:
        text += f" of {row['candidates']} ({row['candidates_diverged']} diverged"
        text += f", {row['candidates_failed']} failed)" if row["candidates_failed"] else ")"
    return text.replace("|", "/")


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The best peer by test fit % (a diverged or failed peer does not count) against fuzzy."""
    peers = [r for r in rows if r["method"] in ("arx", *PEER_PACKAGES) and r["status"] == "ok"]
    best = max(peers, key=lambda r: r["fit"], default=None)
    fuzzy = next((r for r in rows if r["method"] == "fuzzy"), None)
    fuzzy_fit = fuzzy.get("fit") if fuzzy else None
    if best is None or fuzzy is None or fuzzy["status"] in ("error", "skipped"):
        beats = "n/a"
    elif fuzzy_fit is None:
        beats = "no (diverged)"
    else:
        beats = "yes" if fuzzy_fit > best["fit"] else "no"
    plain = next((r for r in rows if r["method"] == "fuzzy_plain"), None)
    ratio = None  # what the default's input-feature comparison costs
    if fuzzy and plain and fuzzy.get("fit_seconds") and plain.get("fit_seconds"):
        ratio = fuzzy["fit_seconds"] / plain["fit_seconds"]
    return {"best_peer": best["method"] if best else None,
            "best_peer_fit": best["fit"] if best else None,
            "fuzzy_fit": fuzzy_fit, "fuzzy_beats_best_peer": beats,
            "features_time_ratio": ratio}


def environment(argv: Sequence[str], script: str = "scripts/bench_accuracy.py") -> dict[str, Any]:
    versions: dict[str, str | None] = {"torchfuzzy": torchfuzzy.__version__}
    for dist in ("torch", "numpy", "sysidentpy", "nfoursid", "pandas"):
        try:
            versions[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            versions[dist] = None
    root = Path(torchfuzzy.__file__).resolve().parents[1]
    try:  # which torchfuzzy ran: the commit of the checkout it was imported from
        commit = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty"],
                                capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return {
        "torchfuzzy_path": str(root), "torchfuzzy_commit": commit or None,
        "command": shlex.join(["python", script, *argv]),
        "date_utc": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "machine": platform.machine(), "platform": platform.platform(),
        "processor": platform.processor(), "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
        "python": platform.python_version(),
        "versions": versions,
    }


def _strict(obj: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, then a non-finite float to None with a reason."""

    def plain(obj: Any) -> Any:
        if isinstance(obj, dict):
            return {str(k): plain(v) for k, v in obj.items()}
        if isinstance(obj, (list, tuple)):
            return [plain(v) for v in obj]
        return obj.item() if isinstance(obj, np.generic) else obj

    return finite_json(plain(obj))


def _reject_constant(name: str) -> None:
    raise ValueError(f"results.json must be strict JSON, found {name}")


# ---------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA,
                        help=f"folder of DaISy recordings (default {DEFAULT_DATA})")
    parser.add_argument("--out", type=Path, default=Path("runs/bench_accuracy"))
    parser.add_argument("--only", nargs="+", metavar="NAME",
                        help="cases to run, by name or glob (e.g. robot_arm 'narx*')")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    parser.add_argument("--seeds", nargs="+", type=int, default=list(SEEDS),
                        help="seeds of the known-truth suite")
    parser.add_argument("--repeat", type=int, default=1, metavar="N",
                        help="run every method N times in rounds: fit_seconds is the median")
    parser.add_argument("--quick", action="store_true",
                        help="tiny grids, short synthetic records, tiny fuzzy iteration counts")
    parser.add_argument("--n", type=int, metavar="N",
                        help=f"samples of each synthetic case, half of them for training "
                        f"(default {FULL['synthetic_n']}, {QUICK['synthetic_n']} with --quick): "
                        "how α̂ and the fit move with the length of the record")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error(f"--repeat must be >= 1, got {args.repeat}")
    if args.n is not None and args.n < MIN_SYNTHETIC_N:
        parser.error(f"--n must be >= {MIN_SYNTHETIC_N} (shorter records say nothing of how "
                     f"α̂ converges), got {args.n}")
    previous = torch.get_num_threads()
    torch.set_num_threads(THREADS)
    try:
        return run(args, argv, parser)
    finally:  # leave an importing process (the tests) as it was
        torch.set_num_threads(previous)


def run(args: argparse.Namespace, argv: list[str], parser: argparse.ArgumentParser
        ) -> dict[str, Any]:
    """The benchmark for parsed arguments: every case, every method, then the files."""
    grid = QUICK if args.quick else FULL
    meta = environment(argv)
    t_start = time.perf_counter()

    if not args.data.is_dir():
        print(f"no recordings: {args.data} is not a folder", file=sys.stderr)
    cases = benchmark_cases(args.data, args.seeds, args.n or grid["synthetic_n"])
    if args.only:
        cases = matching(cases, args.only)
        if not cases:
            parser.error(f"--only {' '.join(args.only)} matches no case")

    meta["warm_up_seconds"] = warm_up(args.methods)
    results = []
    for i, case in enumerate(cases, 1):
        n_train = split_half(len(case.y))
        print(f"[{i}/{len(cases)}] {case.name}: {n_train} train, {len(case.y) - n_train} test, "
              f"{case.u.shape[1]} input(s)", file=sys.stderr, flush=True)
        runs: dict[str, list[dict[str, Any]]] = {method: [] for method in args.methods}
        for round_ in range(args.repeat):
            for method in args.methods:
                row = run_method(method, case, grid)
                runs[method].append(row)
                shown = (f"fit {row['fit']:.1f} %" if row.get("fit") is not None
                         else row.get("reason", row["status"]))
                which = f" run {round_ + 1}/{args.repeat}" if args.repeat > 1 else ""
                print(f"    {method:<12} {shown} ({row.get('fit_seconds') or 0:.1f} s){which}",
                      file=sys.stderr, flush=True)
        rows = [merge_repeats(runs[method]) for method in args.methods]
        summary = {**summarise(rows), "noise_ceiling_fit": noise_ceiling(case)}
        results.append({"name": case.name, "kind": case.kind, **case.info, "n": len(case.y),
                        "n_train": n_train, "n_test": len(case.y) - n_train,
                        "n_inputs": case.u.shape[1], "methods": rows, "summary": summary})

    meta["wall_seconds"] = time.perf_counter() - t_start
    protocol = {"split": "first half trains, second half tests (middle row to the test half)",
                "selection": f"fit on the first {1 - HOLDOUT:.0%} of the training part, free-run "
                             "the rest from the measured past, lowest RMSE, refit on all of it",
                "divergence": "non-finite or |y_hat - c| > 100 r (training output range)",
                "grids": {k: list(v) if isinstance(v, range) else v for k, v in grid.items()}}
    document = _strict({"meta": meta, "protocol": protocol, "cases": results})
    text = json.dumps(document, indent=2, allow_nan=False)
    json.loads(text, parse_constant=_reject_constant)
    table = markdown(document["cases"])
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(text + "\n")
    (args.out / "results.md").write_text(table + "\n")
    print(table)
    print(f"\n{len(cases)} case(s) in {meta['wall_seconds']:.0f} s; wrote {args.out}/results.json",
          file=sys.stderr)
    return document


if __name__ == "__main__":
    main()
