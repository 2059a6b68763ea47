"""Structure selection: orders, delays and a starting α, scored on the free-run error.

Like MATLAB's ``arxstruc``/``selstruc``, but every candidate is judged by what a plant model
must do — run free — and not by its one-step error: for each (na, nb, nk, α) the one-rule
fractional ARX is fitted by least squares on the first part of the training rows and then
simulated over the held-out tail, warmed up by the measured past. The lowest held-out RMSE wins.

The one-rule model is linear, so its free run is a linear recursion: with
g(d) = Σ_i θ_yi w_{d-i}(α) it reads ŷ(k) - Σ_{d≥1} g(d) ŷ(k-d) = c(k) + (the measured past's
share), a lower-triangular Toeplitz system that one ``solve_triangular`` answers exactly — no
per-step Python loop, so thousands of candidates cost a few seconds.

Several recordings of different lengths come padded at the end, with their ``lengths``; each
has its own held-out start ``t0`` (one LS fit over all their fitted rows, one free run per
recording).

Shape:
    ``u`` ``(batch, time, n_inputs)``, ``y`` ``(batch, time, 1)``, already centred on the
    operating point.
"""

from __future__ import annotations

import itertools
import math
from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from .._io import finite_json
from ..consequent import _solve_one_rule, _solve_one_rule_batch
from ..distributed import (
    all_int,
    all_max,
    all_min,
    gather_list,
    gather_rows,
    rank,
    world_size,
)
from ..functional import (
    _alpha_tensor,
    _causal_conv_fft,
    _gl_difference,
    _next_fast_len,
    _series_inverse,
    _weights,
    gl_weights,
)
from ..regressors import _k0, lag_regressor
from .recordings import pooled_mse, split_groups
from .settings import Settings

# Golden-section steps of the α refinement: the bracket shrinks to 0.618^10 ≈ 1 % of two grid
# steps, finer than the later free-run stage needs to start from.
ALPHA_STEPS = 10

# The α refinement keeps the runs of its last this many orders: one golden search's points (at
# 1e6 samples each run holds ~20 MiB; twice as many saved 10 % more of the search's time).
REFINE_KEEP = ALPHA_STEPS + 2

# Above this many (tail × length) entries a held-out free run is solved by FFT products
# (O(N log N)) instead of the dense triangular system (O(N²) memory). On either path the least
# squares of every candidate inside the search's span come from one QR factor per α.
DENSE_MAX = 1 << 22

# On the FFT path the held-out free run scores at most this many samples of each tail (its
# first ones, after the whole measured past): a candidate then costs O(1), not O(N), beyond
# recordings of about 4 · TAIL_MAX samples (training samples).
TAIL_MAX = 4096

__all__ = [
    "Candidate",
    "LinearFreeRun",
    "Structure",
    "alpha_grid",
    "choose_structure",
    "search_structure",
]


@dataclass(frozen=True)
class Candidate:
    """A structure, its score (the held-out free-run RMSE; ``inf`` when it diverges there or
    one tail earlier), and where both tails were run, each one's RMSE."""

    na: int
    nb: tuple[int, ...]
    nk: tuple[int, ...]
    alpha: float
    rmse: float
    tail: float | None = None
    earlier: float | None = None

    def to_dict(self) -> dict:
        out = {
            "na": self.na,
            "nb": list(self.nb),
            "nk": list(self.nk),
            "alpha": self.alpha,
            "rmse": finite_json(self.rmse),
        }
        if self.earlier is not None:  # also run one tail earlier: its RMSE there
            out["earlier_rmse"] = finite_json(self.earlier)
        return out


class LinearFreeRun:
    """Held-out free-run error of one-rule fractional ARX models at one α.

    Args:
        u, y: training signals (centred).
        alpha: the order.
        t0: first sample of the held-out tail (the fit uses rows k < t0), or one per
            experiment.
        lengths: each experiment's real samples (padded at the end; default all of them).
        ridge: relative ridge of the LS solve.
        divergence_factor: a run leaving centre ± factor · half-range of the training output
            counts as diverged (SPEC §5.3).
        span: ``(na, lags)``: the QR factor of the fitted rows is computed once for the
            output lags 1..na and the input lags 0..lags-1 of every input, and a candidate
            inside that span takes its least squares from it, and a dense tail its rows from
            that φ (``None``: each candidate builds and solves its own; the same numbers to
            rounding, up to 1.2× the time on the DaISy recordings, scripts/bench_structure.py).
        spectra: a cache of the signals' spectra shared by the runs of several α over the same
            ``u``, ``y`` and ``t0``: on the FFT path Δ^α then transforms only the weights
            (:func:`_difference`, the same values as ``_gl_difference``).
        bias: a constant term in the model (fitted with θ, last entry): a DC path that does not
            pass through Δ^α, so the equilibrium need not lie on the operating point.
    """

    def __init__(
        self,
        u: Tensor,
        y: Tensor,
        alpha: float,
        t0: int | Sequence[int],
        *,
        lengths: Sequence[int] | None = None,
        ridge: float = 1e-8,
        divergence_factor: float = 100.0,
        span: tuple[int, int] | None = None,
        spectra: dict[int, Tensor] | None = None,
        bias: bool = False,
    ) -> None:
        B, T = y.shape[:2]
        self.bias = bias
        self.starts = (t0,) * B if isinstance(t0, int) else tuple(t0)
        self.groups = split_groups(self.starts, (T,) * B if lengths is None else lengths)
        fft_only = all((n - t0) * n > DENSE_MAX for _, t0, n in self.groups)
        if fft_only:
            # FFT path only: nothing after the scored tails is read, so Δ^α stops there.
            T = max(min(n, t0 + TAIL_MAX) for _, t0, n in self.groups)
            u, y = u[:, :T], y[:, :T]
        self.u, self.y, self.ridge = u, y, ridge
        a = _alpha_tensor(alpha, dtype=y.dtype, device=y.device)
        if fft_only and spectra is not None:
            d, self.w = _difference(torch.cat([y, u], dim=-1), a, spectra)
        else:
            d = _gl_difference(torch.cat([y, u], dim=-1), a, dim=1)
            self.w = gl_weights(a, T)
        self.dy, self.du = d[..., :1], d[..., 1:]
        head = torch.cat([y[idx, :t0].reshape(-1) for idx, t0, _ in self.groups])
        lo, hi = all_min(head.amin()), all_max(head.amax())  # over every process's recordings
        self.first_start = all_int(min(self.starts), "min", like=y)
        self.centre = 0.5 * (lo + hi)
        self.bound = divergence_factor * torch.clamp(0.5 * (hi - lo), min=1e-300)
        # A short group's tail is run as the dense triangular system, read from strided windows
        # of g (no index matrix); a long one's by FFT products (no (tail × length) matrix).
        self.dense = [(n - t0) * n <= DENSE_MAX for _, t0, n in self.groups]
        # FFT path: the measured past's share of Δ^α ŷ(k), Σ_{j<t0} w_{k-j} y(j), is the same
        # for every candidate at this α: Δ^α y(k) less the tail's own part (a short product).
        self.past: dict[int, Tensor] = {}
        for g, ((rows, t0, n), dense) in enumerate(zip(self.groups, self.dense)):
            if not dense:
                stop = min(n, t0 + TAIL_MAX)
                tail = _causal_conv_fft(y[rows, t0:stop, 0], self.w[: stop - t0])
                past = self.dy[rows, :stop, 0].clone()
                past[:, t0:] -= tail
                self.past[g] = past
        self.span_phi: Tensor | None = None  # the span's φ, where a dense tail reads it
        self.low: Tensor | None = None  # the span's lags of the rows below its first (_factor)
        self.factor = None if span is None else self._factor(*span)

    def _factor(self, na: int, lags: int) -> tuple[int, int, Tensor] | None:
        """``(na, lags, R)``: R of the QR factorisation of [φ | y] over the fitted rows k >= k0
        of the span's φ (R^T R is its Gram matrix: every candidate's normal equations are a
        part of it)."""
        m, T = self.du.shape[-1], self.y.shape[1]
        k0 = max(na, lags - 1)
        if self.first_start <= k0:
            return None
        phi = lag_regressor(self.dy, self.du, na, (lags,) * m, (0,) * m)
        row = torch.arange(T - k0, device=phi.device)[None, :]
        fit = row < torch.tensor(self.starts, device=phi.device)[:, None] - k0
        ones = phi.new_ones(*phi.shape[:-1], int(self.bias))
        X = torch.cat([phi[fit], ones[fit], self.y[:, k0:][fit]], dim=-1)
        R = torch.linalg.qr(X, mode="r").R
        if world_size() > 1:  # the factor of every process's rows: R of their stacked Rs
            R = torch.linalg.qr(gather_rows(R), mode="r").R
        # The rows below k0, every lag of the span behind k0 zeros (times before the recording):
        # a candidate's own rows there, k >= its k0, read no zero, and are a gather of these.
        def front(x: Tensor) -> Tensor:
            return torch.cat([x.new_zeros(x.shape[0], k0, x.shape[-1]), x[:, :k0]], dim=1)

        self.low = lag_regressor(front(self.dy), front(self.du), na, (lags,) * m, (0,) * m)
        # A dense tail's rows are the span's columns of φ: kept (a short recording's, a few
        # hundred kB) so that a candidate's forcing is one column gather, not its own φ.
        self.span_phi = phi if any(self.dense) else None
        return na, lags, R

    def _columns(self, na: int, nb: tuple[int, ...], nk: tuple[int, ...]) -> list[int]:
        """The span's φ columns of a candidate inside it (output lags, then each input's)."""
        span_na, lags, _ = self.factor
        return list(range(na)) + [
            span_na + j * lags + lag
            for j, (b, k) in enumerate(zip(nb, nk))
            for lag in range(k, k + b)
        ]

    def _in_span(
        self, na: int, nb: tuple[int, ...], nk: tuple[int, ...]
    ) -> tuple[list[int], list[int], int, int] | None:
        """``(lagged, cols, k0, first)`` of a candidate inside the span: its φ columns of the
        span's φ, those with the constant's column of the factor, its first row and the span's;
        ``None`` when it is outside (or there is no factor)."""
        if self.factor is None:
            return None
        span_na, lags, R = self.factor
        if na > span_na or any(b and k + b > lags for b, k in zip(nb, nk)):
            return None
        lagged = self._columns(na, nb, nk)
        cols = lagged + ([R.shape[-1] - 2] if self.bias else [])
        return lagged, cols, _k0(na, nb, nk), max(span_na, lags - 1)

    def _too_short(self, na: int, nb: tuple[int, ...], nk: tuple[int, ...]) -> bool:
        """Fewer fitted rows than the candidate has parameters, plus one."""
        return self.first_start - _k0(na, nb, nk) < na + sum(nb) + int(self.bias) + 1

    def _theta(self, na: int, nb: tuple[int, ...], nk: tuple[int, ...]) -> Tensor | None:
        """θ from the span's factor, with the few rows below the span's first row added as
        they are; ``None`` when the candidate is outside the span."""
        inside = self._in_span(na, nb, nk)
        if inside is None:
            return None
        lagged, cols, k0, first = inside
        R = self.factor[2]
        low = self.low[:, k0:first][..., lagged]  # rows k0 … first-1
        low = torch.cat([low, low.new_ones(*low.shape[:-1], int(self.bias))], dim=-1)
        if rank() > 0:  # R is every process's: its rows enter the summed normal equations once
            R = R[:0]
        phi = torch.cat([R[:, cols], low.reshape(-1, len(cols))])
        target = torch.cat([R[:, -1], self.y[:, k0:first, 0].reshape(-1)])
        return _solve_one_rule(phi, target, ridge=self.ridge)

    def rmse(self, na: int, nb: tuple[int, ...], nk: tuple[int, ...]) -> float:
        """Fit by LS on the rows before ``t0``, free-run the tail, return the RMSE there."""
        y = self.y
        k0 = _k0(na, nb, nk)
        if self._too_short(na, nb, nk):
            return math.inf
        theta = self._theta(na, nb, nk)
        phi = None
        if theta is None:
            phi = lag_regressor(self.dy, self.du, na, nb, nk)  # rows k0 … T-1
            target = y[:, k0:, 0]
            row = torch.arange(phi.shape[1], device=y.device)[None, :]
            fit = row < torch.tensor(self.starts, device=y.device)[:, None] - k0
            theta = _solve_one_rule(phi[fit], target[fit], ridge=self.ridge, bias=self.bias)
        cols = self._columns(na, nb, nk) if phi is None else None
        errors, diverged = [], False
        for g, ((idx, t0, n), dense) in enumerate(zip(self.groups, self.dense)):
            with torch.no_grad():
                if not dense:
                    stop = min(n, t0 + TAIL_MAX)
                    y_sim = self._fft_run(g, theta, na, nb, nk, idx, t0, stop)
                else:
                    stop = n
                    if phi is None:  # θ came from the factor: the tail's rows of the span's φ
                        first = self.y.shape[1] - self.span_phi.shape[1]
                        rows = self.span_phi[idx, t0 - first : n - first][..., cols]
                    else:
                        rows = phi[idx, t0 - k0 : n - k0]
                    y_sim = _dense_run(
                        _feedback(theta, self.w, na, y.shape[1] + 1),
                        self._forcing(rows, theta, na),  # the input part
                        y[idx, :t0, 0],
                    )
            if not bool(torch.isfinite(y_sim).all()) or bool(
                ((y_sim - self.centre).abs() > self.bound).any()
            ):
                diverged = True
                break
            errors.append(y[idx, t0:stop, 0] - y_sim)
        # A run that diverges on any process makes the pooled sum infinite on every one.
        value = float(pooled_mse([y.new_full((1,), math.inf)] if diverged else errors).sqrt())
        return value if math.isfinite(value) else math.inf

    def _forcing(self, phi: Tensor, theta: Tensor, na: int) -> Tensor:
        """The rows' part of ŷ that does not feed back: the input lags' and the constant."""
        if self.bias:
            return phi[..., na:] @ theta[na:-1] + theta[-1]
        return phi[..., na:] @ theta[na:]

    def _fft_run(
        self,
        g: int,
        theta: Tensor,
        na: int,
        nb: tuple[int, ...],
        nk: tuple[int, ...],
        rows: slice | list[int],
        t0: int,
        stop: int,
    ) -> Tensor:
        """Group ``g``'s free run over samples t0 … stop-1: the input part and the measured
        past's share (``self.past``) as the forcing of the tail's own recursion, whose
        solution is one product with the series inverse of 1 - Σ g(d) z^d."""
        k0, L = _k0(na, nb, nk), stop - t0
        window = slice(t0 - k0, stop)
        phi = lag_regressor(self.dy[rows, window], self.du[rows, window], na, nb, nk)
        past = self.past[g]
        share = sum(theta[i - 1] * past[:, t0 - i : stop - i] for i in range(1, na + 1))
        forcing = self._forcing(phi, theta, na) + share
        h = _series_inverse(torch.cat([theta.new_ones(1), -_feedback(theta, self.w, na, L)[1:]]), L)
        return _causal_conv_fft(forcing, h)


class _GridRuns:
    """The runs of the α grid scored together: a candidate's least squares and tail runs at
    every α of the grid in one batch of small solves. A candidate costs its few dozen tensor
    operations once for the grid, not once per α (on recordings of a few thousand samples the
    operations' overhead, not their flops, was the search's time). The same numbers as each
    run's :meth:`LinearFreeRun.rmse`, to rounding.

    Only where every run has its QR factor and dense tails, in one process (``ok``); elsewhere,
    and for a candidate outside the span (``rmse`` gives ``None``), each run scores its own.
    """

    def __init__(self, runs: Sequence[LinearFreeRun]) -> None:
        first = runs[0]
        self.first = first
        self.ok = (
            len(runs) > 1
            and world_size() == 1
            and all(first.dense)
            and all(r.factor is not None for r in runs)
        )
        if not self.ok:
            return
        self.R = torch.stack([r.factor[2] for r in runs])  # (α, r, P + bias + 1)
        self.low = torch.stack([r.low for r in runs])  # (α, B, k0, P)
        self.span_phi = torch.stack([r.span_phi for r in runs])  # (α, B, T - k0, P)
        self.w = torch.stack([r.w for r in runs])  # (α, T)

    @torch.no_grad()
    def rmse(self, na: int, nb: tuple[int, ...], nk: tuple[int, ...]) -> list[float] | None:
        """The held-out RMSE at every α of the grid (``None``: outside the span)."""
        run, y = self.first, self.first.y
        n_alpha = self.w.shape[0]
        if run._too_short(na, nb, nk):
            return [math.inf] * n_alpha
        inside = run._in_span(na, nb, nk)
        if inside is None:
            return None
        lagged, cols, k0, first = inside
        low = self.low[:, :, k0:first][..., lagged]
        low = torch.cat([low, low.new_ones(*low.shape[:-1], int(run.bias))], dim=-1)
        phi = torch.cat([self.R[..., cols], low.reshape(n_alpha, -1, len(cols))], dim=1)
        below = y[:, k0:first, 0].reshape(1, -1).expand(n_alpha, -1)
        theta = _solve_one_rule_batch(
            phi, torch.cat([self.R[..., -1], below], dim=1), ridge=run.ridge
        )
        g = _feedback_batch(theta, self.w, na, y.shape[1] + 1)
        gains = theta[:, na : len(lagged), None]  # the input lags'
        offset = theta[:, -1, None, None] if run.bias else 0.0
        start = y.shape[1] - self.span_phi.shape[2]  # the span φ's first sample
        sq, count = y.new_zeros(n_alpha), 0
        bad = torch.zeros(n_alpha, dtype=torch.bool, device=y.device)
        for idx, t0, n in run.groups:
            rows = self.span_phi[:, idx, t0 - start : n - start][..., lagged[na:]]
            forcing = (rows @ gains[:, None])[..., 0] + offset  # (α, B, L)
            y_sim = _dense_run_batch(g, forcing, y[idx, :t0, 0])
            bad |= ~torch.isfinite(y_sim).flatten(1).all(-1)
            bad |= ((y_sim - run.centre).abs() > run.bound).flatten(1).any(-1)
            e = y[idx, t0:n, 0] - y_sim
            sq, count = sq + e.square().flatten(1).sum(-1), count + e[0].numel()
        values = (sq / count).sqrt().masked_fill(bad, math.inf).tolist()
        return [v if math.isfinite(v) else math.inf for v in values]


def _feedback_batch(theta: Tensor, w: Tensor, na: int, n: int) -> Tensor:
    """:func:`_feedback` of every α's θ ``(α, ·)`` and weights ``(α, T)``: ``(α, n)``."""
    if na == 0:
        return theta.new_zeros(theta.shape[0], n)
    padded = torch.cat([w.new_zeros(w.shape[0], na), w[:, : n - 1]], dim=-1)
    return (padded.unfold(-1, na, 1)[:, :n] @ theta[:, :na].flip(-1)[..., None])[..., 0]


def _dense_run_batch(g: Tensor, c: Tensor, past: Tensor) -> Tensor:
    """:func:`_dense_run` of every α: g ``(α, n)``, c ``(α, B, L)``, past ``(B, t0)``."""
    t0, L, n = past.shape[-1], c.shape[-1], g.shape[-1]
    if L == 0:
        return c
    windows = g.flip(-1).unfold(-1, t0, 1)[:, n - t0 - L : n - t0]  # (α, L, t0)
    share = (past @ windows.mT).flip(-1)  # (α, B, L)
    own = torch.cat([g.new_zeros(g.shape[0], L - 1), -g[:, :L]], dim=-1).unfold(-1, L, 1)
    return torch.linalg.solve_triangular(
        own.flip(-1), (c + share).mT, upper=False, unitriangular=True
    ).mT


def _difference(x: Tensor, alpha: Tensor, spectra: dict[int, Tensor]) -> tuple[Tensor, Tensor]:
    """``(Δ^α x along time, the GL weights)``: ``_gl_difference``'s FFT product, operation for
    operation, with x's spectrum taken from ``spectra`` (computed on first use). The α
    refinement evaluates ~130 orders on the same signals: two of its five transforms of the
    whole recording are then done once."""
    T = x.shape[1]
    w = _weights(alpha, T)
    nfft = _next_fast_len(2 * T - 1)
    if nfft not in spectra:
        spectra[nfft] = torch.fft.rfft(x.movedim(1, -1), n=nfft)
    d = torch.fft.irfft(spectra[nfft] * torch.fft.rfft(w, n=nfft), n=nfft)[..., :T]
    return d.movedim(-1, 1), w


def _feedback(theta: Tensor, w: Tensor, na: int, n: int) -> Tensor:
    """g(d) = Σ_i θ_i w_{d-i}, d = 0 … n-1: ŷ(k) depends on ŷ(k-d) through Δ^α ŷ(k-i).

    One product with the length-na windows of w behind na zeros (window d holds w_{d-na} …
    w_{d-1}, zero where negative), not a pass over w per output lag."""
    if na == 0:
        return theta.new_zeros(n)
    padded = torch.cat([w.new_zeros(na), w[: n - 1]])
    return padded.unfold(0, na, 1)[:n] @ theta[:na].flip(0)


def _dense_run(g: Tensor, c: Tensor, past: Tensor) -> Tensor:
    """The tail's free run as the lower-triangular system it is (what short recordings have
    always taken): ŷ(t0+k) = c(k) + Σ_{j<t0} g(t0+k-j) y(j) + Σ_{j<k} g(k-j) ŷ(t0+j), where
    g(0) = 0 (no feedback without delay). Both Toeplitz matrices are strided windows of g, so
    nothing of (tail × length) entries is gathered: a quarter of the time of the gather it was.

    Args:
        g: the feedback g(0 … n-1), n > t0 + L.
        c: ``(B, L)`` the input part of each tail step.
        past: ``(B, t0)`` the measured outputs before the tail.
    """
    t0, L, n = past.shape[-1], c.shape[-1], g.shape[0]
    if L == 0:
        return c
    # g(t0 + k - j), j = 0 … t0-1, is a window of the reversed g: row L-1-k of these windows
    windows = g.flip(0).unfold(0, t0, 1)[n - t0 - L : n - t0]
    share = (past @ windows.T).flip(-1)  # the measured past's share of each tail step
    # row k: -g(k - j) for j < L, zero above the diagonal (the unit diagonal is not read)
    own = torch.cat([g.new_zeros(L - 1), -g[:L]]).unfold(0, L, 1).flip(-1)
    return torch.linalg.solve_triangular(own, (c + share).T, upper=False, unitriangular=True).T


def _per_input(values: Iterable[int], n_inputs: int) -> list[tuple[int, ...]]:
    return [(v,) * n_inputs for v in values]


def search_structure(
    u: Tensor,
    y: Tensor,
    t0: int | Sequence[int],
    *,
    lengths: Sequence[int] | None = None,
    na: int | None,
    nb: Sequence[int] | None,
    nk: Sequence[int] | None,
    alphas: Sequence[float],
    max_order: int = 10,
    max_delay: int = 3,
    ridge: float = 1e-8,
    refine: int = 10,
    tick: Callable[[], None] | None = None,
    bias: bool = False,
    alpha_bounds: tuple[float, float] | None = None,
) -> tuple[Candidate, list[Candidate]]:
    """The structure with the lowest held-out free-run RMSE; ``None`` entries are searched.

    Orders are searched first (na, nb ∈ 1..max_order, one nb shared by the inputs, the delay
    fixed at 1 or as given), then the delays (nk ∈ 0..max_delay, shared) at the best orders,
    each at every α of ``alphas``; then α is refined by golden section between its grid
    neighbours for the ``refine`` best structures (from the grid's last point up to the upper
    bound of ``alpha_bounds`` where given: :func:`alpha_bracket`). Fixed entries stay as given.
    Of the
    candidates within ``PARSIMONY`` of the lowest RMSE, the one with the fewest parameters wins.

    ``tick`` is called after every candidate (a progress bar); with ``bias`` every candidate
    has a constant term.

    Returns:
        ``(best, tried)``: the winner and every candidate evaluated, in order.
    """
    m = u.shape[-1]
    na_grid = [na] if na is not None else list(range(1, max_order + 1))
    nb_grid = [tuple(nb)] if nb is not None else _per_input(range(1, max_order + 1), m)
    nk_first = [tuple(nk)] if nk is not None else _per_input([1], m)
    tried: list[Candidate] = []
    # Every candidate of the grid lies in this span of lags (the QR factor's columns).
    lags = max(b + k for b in (nb or (max_order,)) for k in (nk or (max_delay,)))
    span = (max(na_grid), lags)
    spectra: dict[int, Tensor] = {}  # of u and y, for every α's run
    runs = {
        a: LinearFreeRun(
            u, y, a, t0, lengths=lengths, ridge=ridge, span=span, spectra=spectra, bias=bias
        )
        for a in alphas
    }
    refined = _RefineRuns(u, y, t0, lengths, ridge, spectra, bias)  # the α refinement's orders
    veto = _Veto(_earlier_split(u, y, t0, lengths), ridge, bias)

    batch = _GridRuns([runs[a] for a in alphas])

    def candidate(
        na_: int, nb_: tuple[int, ...], nk_: tuple[int, ...], a: float, rmse: float | None = None
    ) -> Candidate:
        if rmse is None:
            run = runs[a] if a in runs else refined(a)
            rmse = run.rmse(na_, nb_, nk_)
        c = Candidate(na_, nb_, nk_, float(a), rmse)
        if tick is not None:
            tick()
        return c

    def evaluate(grid: Iterable[tuple[int, tuple[int, ...], tuple[int, ...]]]) -> None:
        grid = list(grid)
        scored = {key: batch.rmse(*key) for key in grid} if batch.ok else {}
        for (i, a), key in itertools.product(enumerate(alphas), grid):
            rmse = scored.get(key)
            tried.append(candidate(*key, a, None if rmse is None else rmse[i]))

    evaluate(itertools.product(na_grid, nb_grid, nk_first))
    best = veto.best(tried, settle=True)
    if nk is None:
        delays = [d for d in _per_input(range(0, max_delay + 1), m) if d != best.nk]
        evaluate((best.na, best.nb, d) for d in delays)
        best = veto.best(tried)
    if len(alphas) > 1 and refine and math.isfinite(best.rmse):
        # The grid is coarse: refine α for the few best structures before choosing one, so
        # that a structure is not preferred only because its α fell nearer a grid point.
        tops: list[Candidate] = []
        for c in veto.ranked(tried):
            if all((c.na, c.nb, c.nk) != (t.na, t.nb, t.nk) for t in tops):
                tops.append(c)
            if len(tops) == refine:
                break
        for c in tops:
            tried.extend(_refine_alpha(c, sorted(alphas), candidate, alpha_bounds))
    if math.isfinite(best.rmse):
        best = _parsimonious(list(itertools.takewhile(_near(best), veto.ranked(tried))))
    return veto.report(best), veto.report_all(tried)


class _Veto:
    """A candidate is out where, fitted on the rows before one tail earlier, it diverges over
    that earlier tail: a model that diverges on its own training data is no plant model, and
    the α refinement otherwise finds knife-edge orders that win the tail on the brink of
    instability (flutter: na = 4, nb = 8, α = 0.047, −77.9 % on the test part). Only the
    candidates that could win are run there, best tail first, so the search costs a few runs
    more, not twice as many. Where no candidate of the order grid holds there (or the recordings
    are too short for an earlier tail), the tail alone decides."""

    def __init__(self, split: tuple | None, ridge: float, bias: bool) -> None:
        self.runs = None
        if split is not None:
            u, y, start, stop = split
            self.runs = _RefineRuns(u, y, start, stop, ridge, {}, bias)
        self.earlier: dict[tuple, float] = {}
        self.settled = False  # the grid was scored on the tail alone: nothing held earlier

    def held(self, c: Candidate) -> bool:
        """Whether ``c`` runs one tail earlier without diverging (run on first ask)."""
        if self.runs is None or self.settled:
            return True
        key = (c.na, c.nb, c.nk, c.alpha)
        if key not in self.earlier:
            self.earlier[key] = self.runs(c.alpha).rmse(c.na, c.nb, c.nk)
        return math.isfinite(self.earlier[key])

    def ranked(self, tried: list[Candidate]) -> Iterator[Candidate]:
        """The finite candidates that hold one tail earlier, lowest tail RMSE first (lazily)."""
        ordered = sorted(tried, key=lambda c: c.rmse)
        return (c for c in ordered if math.isfinite(c.rmse) and self.held(c))

    def best(self, tried: list[Candidate], settle: bool = False) -> Candidate:
        first = next(self.ranked(tried), None)
        if first is None and settle and self.runs is not None:
            self.settled = True  # no grid candidate holds one tail earlier: the tail decides
            first = next(self.ranked(tried), None)
        return first if first is not None else min(tried, key=lambda c: c.rmse)

    def report(self, c: Candidate) -> Candidate:
        """``c`` with its RMSE one tail earlier where it was run, ``inf`` as score if out (the
        tail's where nothing held there)."""
        early = self.earlier.get((c.na, c.nb, c.nk, c.alpha))
        if early is None:
            return c
        score = c.rmse if self.settled or math.isfinite(early) else math.inf
        return Candidate(c.na, c.nb, c.nk, c.alpha, score, c.rmse, early)

    def report_all(self, tried: list[Candidate]) -> list[Candidate]:
        return [self.report(c) for c in tried]


def _earlier_split(
    u: Tensor, y: Tensor, t0: int | Sequence[int], lengths: Sequence[int] | None
) -> tuple[Tensor, Tensor, int | list[int], list[int]] | None:
    """``(u, y, starts, stops)`` of the split one tail earlier (rolling origin): each recording
    cut at its held-out start ``t``, its last ``n - t`` samples held out; ``None`` where a
    recording has fewer samples before that than its tail (on every process alike)."""
    n = (y.shape[1],) * y.shape[0] if lengths is None else tuple(lengths)
    stop = [t0] * y.shape[0] if isinstance(t0, int) else list(t0)
    start = [2 * t - m for t, m in zip(stop, n)]
    if all_int(min(start), "min", like=y) < 1:
        return None
    T = max(stop)
    return u[:, :T], y[:, :T], (start[0] if isinstance(t0, int) else start), stop


# Candidates whose held-out RMSE is within this fraction of the best count as equally good; the
# one with the fewest consequent parameters among them is chosen.
PARSIMONY = 0.01


def _parsimonious(tried: list[Candidate]) -> Candidate:
    best = min(tried, key=lambda c: c.rmse)
    if not math.isfinite(best.rmse):
        return best
    return min(filter(_near(best), tried), key=lambda c: (c.na + sum(c.nb), c.rmse))


def _near(best: Candidate) -> Callable[[Candidate], bool]:
    """Whether a candidate is within ``PARSIMONY`` of ``best``'s RMSE."""
    return lambda c: c.rmse <= best.rmse * (1.0 + PARSIMONY)


class _RefineRuns:
    """The one-rule runs of the α refinement by α, each built once while it is among the last
    ``REFINE_KEEP``. The structures refined start mostly from the same grid
    bracket and take the same golden-section steps, so most of their orders are another's: each
    such order then costs its least squares and tail run, not a transform of the recording."""

    def __init__(
        self,
        u: Tensor,
        y: Tensor,
        t0: int | Sequence[int],
        lengths: Sequence[int] | None,
        ridge: float,
        spectra: dict[int, Tensor],
        bias: bool,
    ) -> None:
        self.args, self.lengths, self.ridge, self.spectra = (u, y), lengths, ridge, spectra
        self.bias = bias
        self.t0 = t0
        self.runs: OrderedDict[float, LinearFreeRun] = OrderedDict()

    def __call__(self, alpha: float) -> LinearFreeRun:
        run = self.runs.get(alpha)
        if run is not None:
            self.runs.move_to_end(alpha)
            return run
        run = LinearFreeRun(
            *self.args,
            alpha,
            self.t0,
            lengths=self.lengths,
            ridge=self.ridge,
            spectra=self.spectra,
            bias=self.bias,
        )
        self.runs[alpha] = run
        if len(self.runs) > REFINE_KEEP:
            self.runs.popitem(last=False)
        return run


def _refine_alpha(
    start: Candidate,
    grid: list[float],
    candidate: Callable[[int, tuple[int, ...], tuple[int, ...], float], Candidate],
    bounds: tuple[float, float] | None = None,
) -> list[Candidate]:
    """Golden-section search of α in :func:`alpha_bracket` of ``start``'s α."""
    lo, hi = alpha_bracket(grid, start.alpha, bounds)
    out: list[Candidate] = []

    def cost(a: float) -> float:
        c = candidate(start.na, start.nb, start.nk, a)
        out.append(c)
        return c.rmse

    golden_section(cost, lo, hi)
    return out


def alpha_bracket(
    grid: Sequence[float], alpha: float, bounds: tuple[float, float] | None = None
) -> tuple[float, float]:
    """Where α is refined around the grid point ``alpha``: between its grid neighbours, and
    from the grid's last point up to the upper bound of ``bounds`` (less the 1e-6 of the
    interval that the grid's first point keeps from the lower one). The grid stops at 14/15 of
    the interval, so without it an order above its last point was out of reach: flutter's
    held-out RMSE fell all the way to that point (1.4 of (0, 1.5)) and is lowest at 1.414."""
    i = list(grid).index(alpha)
    lo = grid[i - 1] if i > 0 else grid[0]
    hi = grid[i + 1] if i + 1 < len(grid) else grid[-1]
    if i + 1 == len(grid) and bounds is not None and len(grid) > 1:
        hi = max(hi, bounds[1] - 1e-6 * (bounds[1] - bounds[0]))
    return lo, hi


def golden_section(cost: Callable[[float], float], lo: float, hi: float) -> None:
    """``ALPHA_STEPS`` golden-section steps of ``cost`` on [lo, hi] (the caller keeps what it
    evaluated)."""
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    x1, x2 = b - ratio * (b - a), a + ratio * (b - a)
    f1, f2 = cost(x1), cost(x2)
    for _ in range(ALPHA_STEPS):
        if f1 <= f2:
            b, x2, f2 = x2, x1, f1
            x1 = b - ratio * (b - a)
            f1 = cost(x1)
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + ratio * (b - a)
            f2 = cost(x2)


def _earlier_report(best: Candidate, tried: list[Candidate]) -> dict | None:
    """What one tail earlier gave the winner, as strict JSON: ``None`` where there was no such
    split (too short: no candidate was run there), ``diverged`` where no candidate held there
    (the tail alone decided; the winner may not have been run there itself)."""
    if all(c.earlier is None for c in tried):
        return None
    held = best.earlier is not None and math.isfinite(best.earlier)
    return {"rmse": best.earlier if held else None, "diverged": not held}


# How many structures the report ranks (each at its best α).
RANKING_SIZE = 5


def _ranking(tried: list[Candidate], repeats: int) -> list[dict]:
    """The ``RANKING_SIZE`` best distinct structures, each at its best α, lowest held-out RMSE
    first (a vetoed one, ``inf``, never ranks), with nb and nk per input."""
    out: list[dict] = []
    seen: set[tuple] = set()
    for c in sorted(tried, key=lambda c: c.rmse):
        key = (c.na, c.nb, c.nk)
        if not math.isfinite(c.rmse) or key in seen:
            continue
        seen.add(key)
        out.append(Candidate(c.na, c.nb[::repeats], c.nk[::repeats], c.alpha, c.rmse).to_dict())
        if len(out) == RANKING_SIZE:
            break
    return out


def alpha_grid(bounds: tuple[float, float]) -> list[float]:
    """Ten orders spread over the open interval, the first three close to its lower end.

    Near α = 0 the model is an integer-order ARX, which must stay a candidate even around zero
    (no operating point): Δ^α of a level c decays like c·k^(-α), so α = 0.0015 already moves a
    145 °C plate by about 1 °C over 400 samples, and only α ≈ 1e-6 is ARX to the data's
    precision. A slowly varying signal (a temperature) still feels the long memory of α = 0.02.
    """
    lo, hi = bounds
    fractions = (1e-6, 0.001, 0.2 / 15, *(i / 7.5 for i in range(1, 8)))
    return [lo + f * (hi - lo) for f in fractions]


@dataclass(frozen=True)
class Structure:
    """Orders, delays (per input), the starting α, the input-feature basis (``None``: the
    paper's φ) and its number of partition sets (``None``: the settings' own), whether the
    rules have a constant term, output products and input products, with how they were
    chosen."""

    na: int
    nb: tuple[int, ...]
    nk: tuple[int, ...]
    alpha0: float
    report: dict | None = None
    features: str | None = None
    bias: bool = False
    feature_sets: int | None = None
    products: bool = False
    input_products: bool = False


def _check_length(
    n_samples: int,
    t0: int,
    na: int,
    nb: tuple[int, ...],
    nk: tuple[int, ...],
    recording: int | None = None,
) -> None:
    k0 = _k0(na, nb, nk)
    need_fit = k0 + na + sum(nb) + 1
    if t0 < need_fit or n_samples - t0 < 2:
        what = "the training data have" if recording is None else f"recording {recording} has"
        raise ValueError(
            f"{what} {n_samples} samples: too few to choose the structure on a "
            f"held-out tail (the smallest candidate, na={na} nb={list(nb)} nk={list(nk)}, needs "
            f"{need_fit} samples to fit and 2 to hold out). Use more data, or give na, nb, nk "
            "and alpha0 yourself."
        )


def _starts(t0: int | Sequence[int]) -> int | list[int]:
    """The held-out starts for the report: of every process's recordings in a sharded fit."""
    return t0 if isinstance(t0, int) else gather_list(t0)


def choose_structure(
    s: Settings,
    u: Tensor,
    y: Tensor,
    t0: int | Sequence[int],
    *,
    lengths: Sequence[int] | None = None,
    repeats: int = 1,
    tick: Callable[[], None] | None = None,
    score_fixed: bool = False,
) -> Structure:
    """Resolve the ``"auto"`` entries of ``s`` (na, nb, nk, alpha0) on the held-out free run.

    Args:
        s: the :class:`~torchfuzzy.identification.settings.Settings` (``bias="auto"`` is
            resolved by ``identify``, which calls this with and without; here it is False).
        u, y: training signals, centred on the operating point.
        t0: first sample of the held-out tail, or one per experiment.
        lengths: each experiment's real samples, for recordings padded at the end to one
            length (default: all samples are real); with it, errors name the recording.
        repeats: channels of ``u`` per input (its input features, input by input); each
            input's channels share its nb and nk.
        tick: called after every candidate (a progress bar).
        score_fixed: when nothing is ``"auto"``, still report the given structure's held-out
            RMSE (so that input bases can be compared on it); otherwise it has no report.

    Returns:
        the :class:`Structure`, with nb and nk per input.
    """
    m = u.shape[-1]
    n_inputs = m // repeats
    bias = s.bias is True

    def fixed(v):
        if v == "auto":
            return None
        per = (v,) * n_inputs if isinstance(v, int) else tuple(v)
        return tuple(x for x in per for _ in range(repeats))

    na = None if s.na == "auto" else s.na
    nb, nk = fixed(s.nb), fixed(s.nk)
    if na is not None and nb is not None and nk is not None and s.alpha0 != "auto":
        alpha0, report = float(s.alpha0), None
        if score_fixed:
            run = LinearFreeRun(u, y, alpha0, t0, lengths=lengths, ridge=s.ridge, bias=bias)
            rmse = run.rmse(na, nb, nk)
            given = Candidate(na, nb[::repeats], nk[::repeats], alpha0, rmse).to_dict()
            report = {"best": given, "candidates": 1, "holdout_start": _starts(t0), "fixed": True}
        return Structure(na, nb[::repeats], nk[::repeats], alpha0, report, bias=bias)
    alphas = alpha_grid(s.alpha_bounds) if s.alpha0 == "auto" else [float(s.alpha0)]
    if isinstance(t0, int):
        _check_length(y.shape[1], t0, na or 1, nb or (1,) * m, nk or (1,) * m)
    else:
        for i, (n, t) in enumerate(zip(lengths, t0)):
            _check_length(n, t, na or 1, nb or (1,) * m, nk or (1,) * m, recording=i)
    best, tried = search_structure(
        u,
        y,
        t0,
        lengths=lengths,
        na=na,
        nb=nb,
        nk=nk,
        alphas=alphas,
        max_order=s.max_order,
        max_delay=s.max_delay,
        ridge=s.ridge,
        tick=tick,
        bias=bias,
        alpha_bounds=s.alpha_bounds,
    )
    if not math.isfinite(best.rmse):
        raise ValueError(
            f"every one of the {len(tried)} candidate structures diverges in free run over the "
            "held-out tail of the training data; check the data (units, an input that drives "
            "the output?), give the orders (na, nb, nk) yourself, or use more training data"
        )
    step = alphas[1] - alphas[0] if len(alphas) > 1 else 0.0
    profile = sorted(
        (c.to_dict() for c in tried if (c.na, c.nb, c.nk) == (best.na, best.nb, best.nk)),
        key=lambda c: c["alpha"],
    )
    # At the grid's first point, or at or beyond its last where nothing tried above was better:
    # the held-out RMSE is still falling towards a bound of alpha_bounds.
    at_bound = s.alpha0 == "auto" and (
        abs(best.alpha - alphas[0]) <= 0.05 * step
        or best.alpha >= max(alphas[-1], profile[-1]["alpha"])
    )
    report = {
        "best": best.to_dict(),
        "earlier": _earlier_report(best, tried),
        "candidates": len(tried),
        "ranking": _ranking(tried, repeats),
        "alpha_profile": [{"alpha": c["alpha"], "rmse": c["rmse"]} for c in profile],
        "alpha_at_grid_end": at_bound,
        "holdout_start": _starts(t0),
    }
    return Structure(
        best.na, best.nb[::repeats], best.nk[::repeats], best.alpha, report, bias=bias
    )
