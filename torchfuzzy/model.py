"""``FractionalTSModel``: the fractional-order Takagi–Sugeno fuzzy multi-model (paper eqs 6–13).

    φ(k, α) = [Δ^α y(k-1), …, Δ^α y(k-na), Δ^α u_1(k-nk_1), …, Δ^α u_1(k-nk_1-nb_1+1), …]
    z(k)    = (φ_A(k) - mean) / std                       (antecedent columns A, training stats)
    ŷ(k)    = Σ_l μ̄_l(z(k)) · y_l(k),   y_l(k) = -Σ_i a_li Δ^α y(k-i) + Σ_j b_lj Δ^α u(k-j) [+ c_l]

One commensurate order α (bounded, learnable) is shared by every channel, or, with
``separate_orders``, the output and each input have their own (non-commensurate, as FOMCON
allows: Δ^{α_y} y, Δ^{α_j} u_j; an input's features share its order). The model runs two ways:

- :meth:`~FractionalTSModel.forward` — one-step-ahead prediction (series-parallel): φ from the
  measured y.
- :meth:`~FractionalTSModel.simulate` — free run (parallel): φ from the model's own past outputs,
  Δ^α ŷ over the whole past (warm-up included) computed as ŷ is produced.

Shape:
    u ``(batch, time, n_inputs)``, y ``(batch, time, 1)``; ``(time,)`` and ``(time, channels)``
    are promoted. ``forward`` returns ``(batch, time - max_lag, 1)``, aligned with
    ``y[:, max_lag:]``; ``simulate`` returns ``(batch, horizon, 1)``, aligned with ``u``.

Parameters are created in float64; computations run in the dtype of the data (parameters and
buffers are cast on the fly), and ``.to()`` moves everything, buffers included. Mixed dtypes
follow the input, never refused: a float32 model given float64 data returns float64 (carrying
its parameters' float32 rounding), a float64 model given float32 data returns float32.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from ._checks import as_btc, as_tensor, check_finite, check_floating, check_int, per_input
from ._io import load_envelope, save_envelope
from .consequent import DEFAULT_RIDGE, TSConsequent, _solve_consequents, solve_consequents
from .distributed import all_int, all_max, all_min, row_mean, world_size
from .features import InputFeatures
from .fractional import GLDifference
from .regressors import (
    input_lag_products,
    input_pairs,
    lag_products,
    lag_regressor,
    max_lag,
    output_pairs,
    regressor_names,
)
from .scheduler import GaussianScheduler
from .simulate import DIVERGENCE_FACTOR, SimulationDivergedError, free_run

__all__ = [
    "FractionalTSModel",
    "NotFittedError",
    "RuleBase",
    "SimulationDivergedError",
]

CHECKPOINT_FORMAT = "torchfuzzy.FractionalTSModel"
CHECKPOINT_VERSION = 1


class NotFittedError(ValueError, AttributeError):
    """The model was used before its rule base was set (see :meth:`FractionalTSModel.set_rules`)."""


@dataclass(frozen=True)
class RuleBase:
    """The rule base as plain data, in the paper's sign convention (Tables 2/3).

    Attributes:
        centers: ``(n_rules, d)`` in standardised antecedent units.
        widths: ``(n_rules,)`` or ``(n_rules, d)``.
        a: ``(n_rules, na)``; y_l = -Σ_i a_li Δ^α y(k-i) + …
        b: ``(n_rules, Σ nb)``; … + Σ_j b_lj Δ^α u(k-j), inputs one after the other.
        bias: ``(n_rules,)`` or ``None``.
        alpha: the commensurate fractional order (with separate orders, the output's).
        orders: with separate orders, ``(α_y, α_u1, …)``; else ``()``.
        a_names, b_names: column labels (``a_l1``, …; ``b_l1``, … or ``b1_l1``, … with several
            inputs).
        u0, y0: the operating point: the rules act on u - u0 and y - y0 (all zero: none).
        antecedent: the names of the φ columns the centres live in (those of
            :attr:`FractionalTSModel.regressor_names`).
        p: ``(n_rules, na (na + 1) / 2)`` with output products, else ``None``; … + Σ p_lij
            Δ^α y(k-i) Δ^α y(k-j) (i <= j), in the sign of b.
        p_names: their labels (``p_l1_l2``: the product of the lags 1 and 2).
        q: ``(n_rules, Σ nb (nb + 1) / 2)`` with input products, else ``None``; … + Σ q_lij
            Δ^α u(k-i) Δ^α u(k-j), each input's (or feature's) own lags, in the sign of b.
        q_names: their labels (``q_l1_l2``, ``q2_l1_l2`` with several inputs, ``q[u^2]_l1_l2``
            with features: the lags as b's names count them).
    """

    centers: Tensor
    widths: Tensor
    a: Tensor
    b: Tensor
    bias: Tensor | None
    alpha: float
    a_names: tuple[str, ...]
    b_names: tuple[str, ...]
    u0: tuple[float, ...] = ()
    y0: float = 0.0
    antecedent: tuple[str, ...] = ()
    p: Tensor | None = None
    p_names: tuple[str, ...] = ()
    q: Tensor | None = None
    q_names: tuple[str, ...] = ()
    orders: tuple[float, ...] = ()

    @property
    def n_rules(self) -> int:
        return int(self.a.shape[0])

    def _columns(self) -> tuple[list[str], Tensor]:
        names = [*self.a_names, *self.b_names]
        blocks = [self.a, self.b]
        if self.p is not None:
            names += self.p_names
            blocks.append(self.p)
        if self.q is not None:
            names += self.q_names
            blocks.append(self.q)
        if self.bias is not None:
            names.append("c_l")
            blocks.append(self.bias[:, None])
        return names, torch.cat(blocks, dim=1).detach().cpu().double()

    def to_markdown(self, digits: int = 5) -> str:
        """A markdown table, rows R1…Rn, columns a_l1…, b_l1… (paper Tables 2/3), α in a caption."""
        names, values = self._columns()
        lines = [f"Fractional order α = {self.alpha:.{digits}g}", ""]
        if self.orders:
            inputs = ", ".join(f"{v:.{digits}g}" for v in self.orders[1:])
            lines[0] = (f"Fractional orders: α_y = {self.orders[0]:.{digits}g}, "
                        f"α_u = ({inputs})")
        if any(self.u0) or self.y0:
            u0 = ", ".join(f"{v:.{digits}g}" for v in self.u0)
            lines[1:1] = [f"Operating point: u0 = ({u0}), y0 = {self.y0:.{digits}g}"]
        if self.antecedent:
            lines[-1:-1] = [f"Rules scheduled by: {', '.join(self.antecedent)}"]
        lines.append("| Rule | " + " | ".join(names) + " |")
        lines.append("|---|" + "---:|" * len(names))
        for i, row in enumerate(values.tolist(), start=1):
            lines.append(f"| R{i} | " + " | ".join(f"{v:.{digits}f}" for v in row) + " |")
        return "\n".join(lines) + "\n"

    def to_csv(self) -> str:
        """CSV text with a header ``rule,a_l1,…``; full precision (17 significant digits)."""
        names, values = self._columns()
        lines = [",".join(["rule", *names])]
        for i, row in enumerate(values.tolist(), start=1):
            lines.append(",".join([f"R{i}", *(f"{v:.17g}" for v in row)]))
        return "\n".join(lines) + "\n"


class FractionalTSModel(nn.Module):
    """Fractional-order TS fuzzy multi-model of a MISO system (paper eqs 6–13).

    Args:
        n_inputs: number of input channels m.
        na: number of output lags.
        nb: number of lags per input (int, or one per input).
        nk: delay per input (default 1; 0 allows direct feed-through).
        n_rules: number of rules, or ``None`` until :meth:`set_rules` decides (SKFCM).
        alpha: initial commensurate order, strictly inside ``alpha_bounds`` (with
            ``separate_orders``, a float for all or ``1 + n_inputs`` values).
        alpha_bounds: the open interval of α (scaled sigmoid).
        separate_orders: one order for the output and one per input (α_y, α_u1, …; each
            input's features share its order) instead of the commensurate α; every output
            lag is Δ^{α_y} y(k-i), every input lag Δ^{α_j} u_j(k-nk_j-i).
        bias: one constant per rule (the paper has none).
        antecedent: indices of the φ columns that form the antecedent z (default: all).
        per_dimension_width: one width per rule and antecedent dimension.
        learn_centers: whether centres receive gradients (widths and α always do).
        h: sampling time.
        memory: short-memory window of the GL sums (``None``: the whole past, the default).
        input_features: ``None`` (the paper's φ) or a basis of :mod:`torchfuzzy.features`
            (``"poly"``, ``"partition"``) applied to each input before Δ^α; each feature gets
            its input's ``nb`` and ``nk``. Its range is fitted by :meth:`fit_standardization`.
        feature_degree, feature_sets: the basis' size (highest power; number of sets).
        output_products: the consequents also take the products Δ^α y(k-i) Δ^α y(k-j),
            1 <= i <= j <= na (the last columns of φ, after the lags; never in the antecedent):
            a bilinear feedback such as the academic example's a2 Δ^α y(k-2) Δ^α y(k-1), which
            linear consequents reach only through many rules.
        input_products: the consequents also take the products Δ^α u(k-i) Δ^α u(k-j) of each
            input's (or feature's) own lags, i <= j (after the output products; never in the
            antecedent): a static nonlinearity *after* Δ^α, such as the academic example's
            other reading, (Δ^α u)². They are functions of the input alone: nothing feeds back.

    Attributes:
        gl: the :class:`GLDifference` holding α.
        features: the :class:`~torchfuzzy.features.InputFeatures` or ``None``.
        scheduler: :class:`GaussianScheduler` or ``None`` before :meth:`set_rules`.
        consequent: :class:`TSConsequent` or ``None`` before :meth:`set_rules`.
        z_mean, z_std: buffers, training statistics of the antecedent columns.
        y_range: buffer ``[min, max]`` of the training output (NaN until
            :meth:`fit_standardization`), used to detect divergence; like the statistics, in
            deviations from the operating point.
        u_offset, y_offset: buffers, the operating point (zeros unless
            :meth:`set_operating_point` set one): subtracted from the data by every public
            method, y's added back to every output.

    Shape:
        see the module docstring.
    """

    def __init__(
        self,
        n_inputs: int = 1,
        na: int = 3,
        nb: int | Sequence[int] = 3,
        nk: int | Sequence[int] = 1,
        n_rules: int | None = None,
        *,
        alpha: float | Sequence[float] = 0.5,
        alpha_bounds: tuple[float, float] = (0.0, 1.5),
        separate_orders: bool = False,
        bias: bool = False,
        antecedent: Sequence[int] | None = None,
        per_dimension_width: bool = False,
        learn_centers: bool = False,
        h: float = 1.0,
        memory: int | None = None,
        input_features: str | None = None,
        feature_degree: int = 3,
        feature_sets: int = 3,
        output_products: bool = False,
        input_products: bool = False,
    ) -> None:
        super().__init__()
        self.n_inputs = check_int(n_inputs, "n_inputs", 1)
        self.na = check_int(na, "na", 0)
        self.nb = per_input(nb, n_inputs, "nb", minimum=0)
        self.nk = per_input(nk, n_inputs, "nk", minimum=0)
        self.max_lag = max_lag(self.na, self.nb, self.nk)  # also rejects an empty regressor
        self.features = (
            None
            if input_features is None
            else InputFeatures(
                self.n_inputs, input_features, degree=feature_degree, sets=feature_sets
            )
        )
        # The lags of each channel that enters Δ^α: the inputs, or each input's features.
        p = 1 if self.features is None else self.features.per_input
        self._channel_nb = tuple(b for b in self.nb for _ in range(p))
        self._channel_nk = tuple(k for k in self.nk for _ in range(p))
        # φ: the lags (the antecedent's columns), then the output products and the input
        # products (consequents only).
        self.output_products = bool(output_products)
        self.input_products = bool(input_products)
        self.n_lagged = self.na + sum(self._channel_nb)
        self.n_regressors = (
            self.n_lagged
            + len(output_pairs(self.na, self.output_products))
            + len(input_pairs(self._channel_nb, self.input_products))
        )
        self.antecedent = self._antecedent_columns(antecedent)
        self.bias = bool(bias)
        self.per_dimension_width = bool(per_dimension_width)
        self.learn_centers = bool(learn_centers)
        # The channels that enter Δ^α are [y, lifted u]; with separate orders y uses order 0 and
        # every channel of input j (the input, or each of its features) order j + 1.
        self.gl = GLDifference(
            torch.as_tensor(alpha, dtype=torch.float64),
            groups=self._gl_groups() if separate_orders else None,
            alpha_bounds=alpha_bounds,
            learn_alpha=True,
            h=h,
            memory=memory,
        )
        d = len(self.antecedent)
        self.register_buffer("z_mean", torch.zeros(d, dtype=torch.float64))
        self.register_buffer("z_std", torch.ones(d, dtype=torch.float64))
        self.register_buffer("y_range", torch.full((2,), math.nan, dtype=torch.float64))
        # The operating point: every public method subtracts it from u and y at the door and
        # adds y's back to its outputs, so users work in their own units while the rules see
        # deviations (for α > 0, Δ^α of a constant decays to 0: the model itself has no DC path).
        self.register_buffer("u_offset", torch.zeros(self.n_inputs, dtype=torch.float64))
        self.register_buffer("y_offset", torch.zeros(1, dtype=torch.float64))
        self.scheduler: GaussianScheduler | None = None
        self.consequent: TSConsequent | None = None
        if n_rules is not None:
            self._build(check_int(n_rules, "n_rules", 1))

    # -- settings -------------------------------------------------------------------------------
    @property
    def n_rules(self) -> int | None:
        return None if self.scheduler is None else self.scheduler.n_rules

    @property
    def n_antecedents(self) -> int:
        return len(self.antecedent)

    @property
    def channel_columns(self) -> dict[str, tuple[int, ...]]:
        """φ's column indices by the channel they lag, in φ's order: ``"y"`` (Δ^α y(k-1..na)),
        then each input, or each input's feature (the labels of :attr:`regressor_names`)."""
        out, start = {"y": tuple(range(self.na))}, self.na
        for label, b in zip(self._channel_labels(), self._channel_nb):
            out[label] = tuple(range(start, start + b))
            start += b
        return out

    def set_antecedent(self, antecedent: Sequence[int] | None) -> FractionalTSModel:
        """Schedule the rules by other φ columns (``None``: all of them).

        The rule base lives in the old antecedent's space, so it is dropped (``set_rules``
        again), and the standardisation is reset (``fit_standardization`` again).

        Returns:
            ``self``.

        Raises:
            ValueError: not distinct indices of φ's columns.
        """
        self.antecedent = self._antecedent_columns(antecedent)
        d = len(self.antecedent)
        self.z_mean = torch.zeros(d, dtype=self.z_mean.dtype, device=self.z_mean.device)
        self.z_std = torch.ones(d, dtype=self.z_std.dtype, device=self.z_std.device)
        self.scheduler, self.consequent = None, None
        return self

    def _antecedent_columns(self, antecedent: Sequence[int] | None) -> tuple[int, ...]:
        if antecedent is None:
            return tuple(range(self.n_lagged))
        columns = tuple(int(i) for i in antecedent)
        if (
            not columns
            or len(set(columns)) != len(columns)
            or not all(0 <= i < self.n_lagged for i in columns)
        ):
            names = self.regressor_names[: self.n_lagged]
            products = " of lags (products never schedule the rules)"
            raise ValueError(
                f"antecedent must be distinct indices of φ's {self.n_lagged} columns"
                f"{products if self.n_regressors > self.n_lagged else ''} "
                f"(0 … {self.n_lagged - 1}: "
                f"{names}), got {antecedent!r}"
            )
        return columns

    @property
    def regressor_names(self) -> list[str]:
        return regressor_names(
            self.na,
            self._channel_nb,
            self._channel_nk,
            labels=self._channel_labels(),
            products=self.output_products,
            input_products=self.input_products,
        )

    def _channel_labels(self) -> list[str]:
        inputs = ["u"] if self.n_inputs == 1 else [f"u{j}" for j in range(1, self.n_inputs + 1)]
        return inputs if self.features is None else self.features.names(inputs)

    def _lift(self, u: Tensor) -> Tensor:
        """The channels that enter Δ^α: u itself, or its features (deviation coordinates)."""
        return u if self.features is None else self.features(u)

    @property
    def alpha(self) -> Tensor:
        """The commensurate order α (0-d tensor, differentiable), or with separate orders
        ``(α_y, α_u1, …)`` ``(1 + n_inputs,)``; settable (a float sets every order)."""
        return self.gl.alpha

    @property
    def separate_orders(self) -> bool:
        """Whether the output and each input have their own order."""
        return self.gl.groups is not None

    def split_orders(self) -> FractionalTSModel:
        """Give the output and each input its own order, each starting at the commensurate α:
        the same model (every output unchanged), with ``1 + n_inputs`` orders to fit.

        Returns:
            ``self``.

        Raises:
            ValueError: the orders are separate already.
        """
        if self.separate_orders:
            raise ValueError("the orders are separate already")
        return self._set_orders(self._gl_groups())

    def join_orders(self) -> FractionalTSModel:
        """Back to one commensurate order, α = α_y (the inverse of :meth:`split_orders` where
        the orders are still equal; else the inputs' orders are lost).

        Returns:
            ``self``.

        Raises:
            ValueError: the order is commensurate already.
        """
        if not self.separate_orders:
            raise ValueError("the order is commensurate already")
        return self._set_orders(None)

    def _gl_groups(self) -> tuple[int, ...]:
        p = 1 if self.features is None else self.features.per_input
        return (0, *(j + 1 for j in range(self.n_inputs) for _ in range(p)))

    def _set_orders(self, groups: tuple[int, ...] | None) -> FractionalTSModel:
        """Rebuild ``gl`` with ``groups`` (``None``: one order), every order from the raw
        output order, set exactly (the bounded setter could read a saturated α as its bound)."""
        old = self.gl
        raw = old.raw_alpha.detach().reshape(-1)[0]
        self.gl = GLDifference(
            0.5 * sum(old.alpha_bounds), groups=groups, alpha_bounds=old.alpha_bounds,
            learn_alpha=old.raw_alpha.requires_grad, h=old.h, memory=old.memory,
            method=old.method,
        ).to(dtype=raw.dtype, device=raw.device)
        with torch.no_grad():
            self.gl.raw_alpha.copy_(raw.expand_as(self.gl.raw_alpha))
        return self

    @property
    def output_alpha(self) -> Tensor:
        """The order of the output's differences Δ^α y (0-d): α, or α_y."""
        alpha = self.gl.alpha
        return alpha[0] if alpha.ndim else alpha

    @alpha.setter
    def alpha(self, value: float | Tensor) -> None:
        self.gl.alpha = value

    def settings(self) -> dict:
        """The constructor arguments that rebuild this model (α and rule count as they are now)."""
        return {
            "n_inputs": self.n_inputs,
            "na": self.na,
            "nb": self.nb,
            "nk": self.nk,
            "n_rules": self.n_rules,
            "alpha": self.alpha.detach().cpu().tolist(),
            "alpha_bounds": self.gl.alpha_bounds,
            **({"separate_orders": True} if self.separate_orders else {}),
            "bias": self.bias,
            "antecedent": self.antecedent,
            "per_dimension_width": self.per_dimension_width,
            "learn_centers": self.learn_centers,
            "h": self.gl.h,
            "memory": self.gl.memory,
            **(
                {}
                if self.features is None
                else {
                    "input_features": self.features.basis,
                    "feature_degree": self.features.degree,
                    "feature_sets": self.features.sets,
                }
            ),
            **({"output_products": True} if self.output_products else {}),
            **({"input_products": True} if self.input_products else {}),
        }

    @property
    def operating_point(self) -> tuple[Tensor, Tensor]:
        """``(u0, y0)``: the input levels ``(n_inputs,)`` and output level ``(1,)`` the model
        works around (zeros: none)."""
        return self.u_offset, self.y_offset

    @torch.no_grad()
    def set_operating_point(self, u0: Tensor | float, y0: Tensor | float) -> FractionalTSModel:
        """Set the operating point: ``u0`` one level per input (or one for all), ``y0`` the
        output level. The rest of the model (statistics, rules, θ) is in deviations from it.

        Raises:
            ValueError: wrong sizes or non-finite levels.
        """
        u0_t = torch.as_tensor(u0, dtype=torch.float64).reshape(-1).expand(self.n_inputs)
        y0_t = torch.as_tensor(y0, dtype=torch.float64).reshape(-1)
        if y0_t.numel() != 1 or not bool(torch.isfinite(u0_t).all() & torch.isfinite(y0_t).all()):
            raise ValueError(
                f"the operating point must be {self.n_inputs} finite input level(s) and one "
                f"finite output level, got u0={u0!r}, y0={y0!r}"
            )
        self.u_offset.copy_(u0_t.to(self.u_offset))
        self.y_offset.copy_(y0_t.to(self.y_offset))
        return self

    @property
    def dtype(self) -> torch.dtype:
        """The dtype of the parameters and buffers (``.to()`` moves them together)."""
        return self.gl.raw_alpha.dtype

    @property
    def device(self) -> torch.device:
        """The device of the parameters and buffers."""
        return self.gl.raw_alpha.device

    def _build(self, n_rules: int) -> None:
        like = {"dtype": self.dtype, "device": self.device}
        self.scheduler = GaussianScheduler(
            n_rules,
            self.n_antecedents,
            per_dimension_width=self.per_dimension_width,
            learn_centers=self.learn_centers,
        ).to(**like)
        self.consequent = TSConsequent(n_rules, self.n_regressors, bias=self.bias).to(**like)

    def set_rules(
        self, centers: Tensor, widths: Tensor | float = 1.0, theta: Tensor | None = None
    ) -> FractionalTSModel:
        """Install the rule base: builds scheduler and consequent for ``len(centers)`` rules.

        Args:
            centers: ``(n_rules, n_antecedents)``, in standardised antecedent units (the space
                of :meth:`antecedent`, where SKFCM clusters).
            widths: a scalar, ``(n_rules,)``, or with ``per_dimension_width``
                ``(n_rules, n_antecedents)``; a ``(n_rules,)`` width is repeated over dimensions.
            theta: optional raw consequents ``(n_rules, n_regressors + bias)``; zeros otherwise
                (use :meth:`fit_consequents`).

        Returns:
            ``self``.

        Raises:
            ValueError: wrong shapes, non-positive widths or non-finite values.
        """
        c = as_tensor(centers, "centers")
        check_floating(c, "centers")
        check_finite(c, "centers")
        if c.ndim != 2 or c.shape[1] != self.n_antecedents or c.shape[0] < 1:
            raise ValueError(
                f"centers must have shape (n_rules, {self.n_antecedents}) (one row per rule, one "
                f"column per antecedent), got {tuple(c.shape)}"
            )
        n_rules = int(c.shape[0])
        w = (
            as_tensor(widths, "widths")
            if not isinstance(widths, (int, float))
            else (torch.tensor(float(widths), dtype=torch.float64))
        )
        check_floating(w, "widths")
        if self.per_dimension_width and w.ndim == 1 and w.shape[0] == n_rules:
            w = w[:, None].expand(n_rules, self.n_antecedents)
        expected = (n_rules, self.n_antecedents) if self.per_dimension_width else (n_rules,)
        if w.ndim == 0:
            w = w.expand(expected)
        if tuple(w.shape) != expected:
            raise ValueError(
                f"widths must be a scalar or have shape {expected}, got {tuple(w.shape)}"
            )
        self._build(n_rules)
        assert self.scheduler is not None and self.consequent is not None
        self.scheduler.centers = c
        self.scheduler.widths = w
        if theta is not None:
            self.consequent.load_solution(as_tensor(theta, "theta"))
        return self

    def _require_rules(self) -> tuple[GaussianScheduler, TSConsequent]:
        if self.scheduler is None or self.consequent is None:
            raise NotFittedError(
                "the model has no rules yet: call set_rules(centers, widths) (e.g. from SKFCM) "
                "before forward, simulate or rules"
            )
        return self.scheduler, self.consequent

    # -- data at the door -----------------------------------------------------------------------
    def _check_io(self, u: object, y: object, *names: str, **kw: Any) -> tuple[Tensor, Tensor]:
        """:meth:`_validated` data in the model's internal coordinates (minus the operating
        point)."""
        return self._deviations(*self._validated(u, y, *names, **kw))

    def _validated(
        self,
        u: object,
        y: object,
        u_name: str = "u",
        y_name: str = "y",
        min_length: int | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Checked data ``(batch, time, channels)`` of one dtype, still in the user's units: what
        code outside the model hands on to ``forward`` or ``simulate``, which take off the
        operating point themselves (``_check_io``'s output would lose it twice)."""
        u_t = as_btc(u, u_name)
        y_t = as_btc(y, y_name)
        if u_t.shape[-1] != self.n_inputs:
            raise ValueError(
                f"{u_name} must have {self.n_inputs} input channel(s) (n_inputs), got shape "
                f"{tuple(u_t.shape)} as (batch, time, channels)"
            )
        if y_t.shape[-1] != 1:
            raise ValueError(
                f"{y_name} must have 1 output channel (a MISO model), got shape "
                f"{tuple(y_t.shape)}; fit one model per output"
            )
        if u_t.shape[:2] != y_t.shape[:2]:
            raise ValueError(
                f"{u_name} and {y_name} must have the same batch size and length, got "
                f"{tuple(u_t.shape)} and {tuple(y_t.shape)} as (batch, time, channels)"
            )
        dtype = torch.promote_types(u_t.dtype, y_t.dtype)
        need = self.max_lag + 1 if min_length is None else min_length
        if y_t.shape[1] < need:
            raise ValueError(
                f"{u_name}/{y_name} have {y_t.shape[1]} samples but at least {need} are needed "
                f"(max_lag = {self.max_lag} for na={self.na}, nb={self.nb}, nk={self.nk})"
            )
        return u_t.to(dtype), y_t.to(dtype)

    def _deviations(self, u: Tensor, y: Tensor | None = None) -> tuple[Tensor, Tensor | None]:
        """u and y minus the operating point (the model's internal coordinates)."""
        u = u - self.u_offset.to(u.dtype)
        return u, None if y is None else y - self.y_offset.to(y.dtype)

    # -- the series-parallel path ---------------------------------------------------------------
    def _regressors(self, u: Tensor, y: Tensor) -> Tensor:
        d = self.gl.difference(torch.cat([y, self._lift(u)], dim=-1))
        return self._with_products(
            lag_regressor(d[..., :1], d[..., 1:], self.na, self._channel_nb, self._channel_nk)
        )

    def _with_products(self, phi: Tensor) -> Tensor:
        """φ's lag columns followed by the output products' and the input products', where the
        model has them."""
        blocks = [phi]
        if self.output_products:
            blocks.append(lag_products(phi, self.na))
        if self.input_products:
            blocks.append(self._input_products(phi[..., self.na : self.n_lagged]))
        return torch.cat(blocks, dim=-1) if len(blocks) > 1 else phi

    def _input_products(self, phi_u: Tensor) -> Tensor:
        """The input products' columns from φ's input columns ``phi_u`` ``(..., Σ nb)``."""
        return input_lag_products(phi_u, self._channel_nb)

    def _product_slices(self) -> tuple[slice, slice]:
        """φ's (and θ's) columns of the output products and of the input products (empty
        slices where the model has none): after the lags, in that order."""
        stop = self.n_lagged + len(output_pairs(self.na, self.output_products))
        return slice(self.n_lagged, stop), slice(stop, self.n_regressors)

    def _standardise(self, phi: Tensor) -> Tensor:
        z = phi[..., list(self.antecedent)]
        return (z - self.z_mean.to(phi.dtype)) / self.z_std.to(phi.dtype)

    def regressors(self, u: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        """φ(k, α) and the aligned target y(k), k = max_lag … T-1 (differentiable in α).

        Returns:
            ``(phi, target)``: ``(batch, T - max_lag, n_regressors)``, ``(batch, T - max_lag, 1)``.
        """
        u, y = self._check_io(u, y)
        return self._regressors(u, y), y[:, self.max_lag :]

    def antecedent_samples(self, u: Tensor, y: Tensor) -> Tensor:
        """The standardised antecedent z(k), ``(batch, T - max_lag, n_antecedents)``: the
        samples SKFCM clusters (flatten batch and time)."""
        u, y = self._check_io(u, y)
        return self._standardise(self._regressors(u, y))

    def design(self, u: Tensor, y: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``(phi, memberships, target)`` for :func:`solve_consequents`; differentiable in α,
        widths and centres (for variable projection).

        Raises:
            NotFittedError: no rules yet.
        """
        scheduler, _ = self._require_rules()
        u, y = self._check_io(u, y)
        phi = self._regressors(u, y)
        return phi, scheduler(self._standardise(phi)), y[:, self.max_lag :]

    @torch.no_grad()
    def fit_standardization(
        self, u: Tensor, y: Tensor, *, rows: Tensor | None = None
    ) -> FractionalTSModel:
        """Store the training mean/std of the antecedent columns and the output range (and,
        first, the input features' range).

        The statistics are constants (buffers) computed at the current α: gradients do not flow
        through them. Batch and time are pooled; a constant column keeps std 1.

        Args:
            u, y: training data ``(batch, time, ·)``.
            rows: which regression rows (samples ``max_lag …``) count, ``(batch, time -
                max_lag)`` booleans: recordings padded at the end to one length leave their
                padding out (the first ``max_lag`` samples always count). Default: all.

        Returns:
            ``self``.

        Raises:
            ValueError: with input features, an input constant on ``u`` or a partition finer
                than the data allow.
        """
        u, y = self._check_io(u, y)
        if rows is None:
            rows = torch.ones_like(y[:, self.max_lag :, 0], dtype=torch.bool)
        samples = torch.cat([torch.ones_like(y[:, : self.max_lag, 0], dtype=torch.bool), rows], 1)
        if self.features is not None:
            self.features.fit(u[samples][None])
        z = self._regressors(u, y)[..., list(self.antecedent)][rows]
        if world_size() > 1:  # moments over every process's rows
            mean = row_mean(z)
            std = row_mean((z - mean).square()).sqrt()
            std = std if all_int(z.shape[0], like=z) > 1 else torch.ones_like(mean)
        else:
            mean = z.mean(0)
            std = z.std(0, correction=0) if z.shape[0] > 1 else torch.ones_like(mean)
        std = torch.where(std > 0, std, torch.ones_like(std))
        self.z_mean.copy_(mean.to(self.z_mean.dtype))
        self.z_std.copy_(std.to(self.z_std.dtype))
        y = y[samples]
        y_range = torch.stack([all_min(y.min()), all_max(y.max())])
        self.y_range.copy_(y_range.to(self.y_range.dtype))
        return self

    def fit_consequents(
        self, u: Tensor, y: Tensor, *, ridge: float = DEFAULT_RIDGE, rows: Tensor | None = None
    ) -> FractionalTSModel:
        """Solve the weighted global least squares (eq 20) on (u, y) and load θ.

        ``rows``, ``(batch, time - max_lag)`` booleans, keeps only those regression rows (the
        real rows of recordings padded at the end to one length); default all.

        Returns:
            ``self``.

        Raises:
            NotFittedError: no rules yet.
        """
        _, consequent = self._require_rules()
        with torch.no_grad():
            phi, mu, target = self.design(u, y)
            if rows is not None:
                phi, mu, target = phi[rows], mu[rows], target[rows]
            theta = solve_consequents(phi, mu, target, ridge=ridge, bias=self.bias)
        consequent.load_solution(theta)
        return self

    def solve_theta(self, u: Tensor, y: Tensor, *, ridge: float = DEFAULT_RIDGE) -> Tensor:
        """The LS consequents for (u, y) without loading them, differentiable in α and widths."""
        phi, mu, target = self.design(u, y)
        return _solve_consequents(phi, mu, target[..., 0], ridge=float(ridge), bias=self.bias)

    def forward(self, u: Tensor, y: Tensor) -> Tensor:
        """One-step-ahead prediction ŷ(k) from measured data (series-parallel, eq 13).

        Args:
            u: inputs ``(batch, time, n_inputs)``.
            y: measured output ``(batch, time, 1)``.

        Returns:
            ŷ of shape ``(batch, time - max_lag, 1)``: entry t predicts ``y[:, max_lag + t]``
            (the first ``max_lag`` samples only feed the regressor).

        Raises:
            TypeError: non-floating data.
            ValueError: mismatched or too short data, wrong channel count, NaN/Inf.
            NotFittedError: no rules yet.
        """
        scheduler, consequent = self._require_rules()
        u, y = self._check_io(u, y)
        phi = self._regressors(u, y)
        return consequent(phi, scheduler(self._standardise(phi))) + self.y_offset.to(phi.dtype)

    # -- the parallel path ----------------------------------------------------------------------
    def simulate(
        self,
        u: Tensor,
        y_init: Tensor | None = None,
        u_init: Tensor | None = None,
        *,
        divergence_factor: float | None = DIVERGENCE_FACTOR,
        block_size: int | None = None,
    ) -> Tensor:
        """Free-run simulation (parallel model): φ is built from the model's own outputs.

        Each new ŷ(k) enters Δ^α ŷ through the whole past, warm-up history included (long memory),
        so ŷ(k) = f(Δ^α ŷ(k-1..k-na), Δ^α u(k-nk..)) with Δ^α ŷ(k-1) = h^(-α) Σ_i w_i ŷ(k-1-i),
        where ŷ in the warm-up is the measured y. The input part of φ is computed up front.

        Warm-up: ``y_init`` and ``u_init`` are measured history just before ``u``, at least
        ``max_lag`` samples; the GL sums start at the first warm-up sample (zero history before
        it). Without a warm-up (both ``None``) the system starts at rest at the operating point:
        y and u equal it before the first sample of ``u`` (the GL operator's zero initial
        history, in deviations), and ŷ is produced for every sample of ``u``.

        Computation: time is cut into blocks of ``block_size`` steps; the far past's contribution
        to a whole block is one zero-padded FFT convolution, the in-block history a short running
        sum, so the per-step work is O(block) instead of O(k) (:mod:`torchfuzzy.simulate`, whose
        :func:`~torchfuzzy.simulate.free_run` is this method without the checks).

        Args:
            u: future inputs ``(batch, horizon, n_inputs)``.
            y_init, u_init: warm-up history ``(batch, T0, 1)`` and ``(batch, T0, n_inputs)``.
            divergence_factor: report divergence when |ŷ - c| > factor · max(r, tiny), c and r
                the centre and half-width of the training output range (``y_range``, set by
                :meth:`fit_standardization`); only non-finite outputs are checked while that
                range is unknown or when this is ``None``.
            block_size: steps per block (default: about √(T0 + horizon), at least 32).

        Returns:
            ŷ of shape ``(batch, horizon, 1)``, aligned with ``u``. Differentiable with respect
            to the model's parameters (α, widths, centres, θ) and to ``u``.

        Raises:
            SimulationDivergedError: ŷ became non-finite or left the bound (step and
                experiment reported; checked once per block).
            ValueError: mismatched shapes, a warm-up shorter than ``max_lag``, only one of
                ``y_init``/``u_init``, NaN/Inf in the data.
            NotFittedError: no rules yet.
        """
        self._require_rules()
        u = as_btc(u, "u")
        if u.shape[-1] != self.n_inputs:
            raise ValueError(
                f"u must have {self.n_inputs} input channel(s) (n_inputs), got shape "
                f"{tuple(u.shape)} as (batch, time, channels)"
            )
        if (y_init is None) != (u_init is None):
            raise ValueError(
                "give both y_init and u_init (the measured warm-up history), or "
                "neither (start at rest)"
            )
        u = self._deviations(u)[0]
        if y_init is None:  # at rest at the operating point
            k0 = self.max_lag
            y_w = u.new_zeros(u.shape[0], k0, 1)
            u_w = u.new_zeros(u.shape[0], k0, self.n_inputs)
        else:
            u_w, y_w = self._check_io(u_init, y_init, "u_init", "y_init", min_length=self.max_lag)
            if u_w.shape[0] != u.shape[0]:
                raise ValueError(
                    f"the warm-up has batch size {u_w.shape[0]} but u has "
                    f"{u.shape[0]}; give one history per experiment"
                )
        dtype = torch.promote_types(u.dtype, y_w.dtype)
        if block_size is not None:
            check_int(block_size, "block_size", 1)
        if divergence_factor is not None and not divergence_factor > 0:
            raise ValueError(
                f"divergence_factor must be positive or None, got {divergence_factor!r}"
            )
        y_sim = free_run(
            self,
            u.to(dtype),
            y_init=y_w.to(dtype),
            u_init=u_w.to(dtype),
            divergence_factor=divergence_factor,
            block_size=block_size,
        )
        return y_sim + self.y_offset.to(dtype)

    # -- the rule base as data ------------------------------------------------------------------
    def rules(self) -> RuleBase:
        """The rule base in the paper's convention: a_l = -θ_l on the y-lags, b_l = θ_l on the
        u-lags (eq 12, Tables 2/3).

        Raises:
            NotFittedError: no rules yet.
        """
        scheduler, consequent = self._require_rules()
        theta = consequent.theta.detach()
        a = -theta[:, : self.na]
        b = theta[:, self.na : self.n_lagged]
        outputs_at, inputs_at = self._product_slices()
        products = theta[:, outputs_at] if self.output_products else None
        inputs = theta[:, inputs_at] if self.input_products else None
        if self.n_inputs == 1 and self.features is None:
            b_names = tuple(f"b_l{j}" for j in range(1, self.nb[0] + 1))
        elif self.features is None:
            b_names = tuple(
                f"b{m}_l{j}" for m, nb in enumerate(self.nb, start=1) for j in range(1, nb + 1)
            )
        else:  # one b per feature and lag: b[u^2]_l1
            b_names = tuple(
                f"b[{c}]_l{j}"
                for c, nb in zip(self._channel_labels(), self._channel_nb)
                for j in range(1, nb + 1)
            )
        return RuleBase(
            centers=scheduler.centers.detach().clone(),
            widths=scheduler.widths.detach().clone(),
            a=a.clone(),
            b=b.clone(),
            bias=theta[:, -1].clone() if self.bias else None,
            alpha=float(self.output_alpha.detach()),
            orders=tuple(self.alpha.detach().cpu().tolist()) if self.separate_orders else (),
            a_names=tuple(f"a_l{i}" for i in range(1, self.na + 1)),
            b_names=b_names,
            u0=tuple(float(v) for v in self.u_offset),
            y0=float(self.y_offset[0]),
            antecedent=tuple(self.regressor_names[i] for i in self.antecedent),
            p=None if products is None else products.clone(),
            p_names=tuple(f"p_l{i}_l{j}" for i, j in output_pairs(self.na, self.output_products)),
            q=None if inputs is None else inputs.clone(),
            q_names=self._input_product_names(b_names),
        )

    def _input_product_names(self, b_names: tuple[str, ...]) -> tuple[str, ...]:
        """``q…_li_lj`` from b's names ``b…_li`` (the same prefix per channel and lag count)."""
        pairs = input_pairs(self._channel_nb, self.input_products)
        stem = [name.rsplit("_l", 1) for name in b_names]
        return tuple(
            f"q{stem[a][0][1:]}_l{stem[a][1]}_l{stem[b][1]}" for a, b in pairs
        )

    # -- persistence ----------------------------------------------------------------------------
    #: What the data's columns were, saved with the model so that new data can be read the same
    #: way: ``{"inputs": [names], "output": name, "time": name, "sampling_time": seconds}``, each
    #: entry ``None`` where unknown (``torchfuzzy fit`` records it); ``None`` for a model saved
    #: before models recorded it.
    signals: dict | None = None

    def save(self, path: str | os.PathLike | io.BufferedIOBase) -> None:
        """Write settings, state (parameters and buffers) and :attr:`signals` to ``path`` with
        ``torch.save``.

        A path is written atomically (a failed write leaves the previous file); a binary file
        object is written in place.
        """
        save_envelope(
            {"settings": self.settings(), "state_dict": self.state_dict(), "signals": self.signals},
            path,
            format=CHECKPOINT_FORMAT,
            version=CHECKPOINT_VERSION,
        )

    @classmethod
    def load(
        cls,
        path: str | os.PathLike | io.BufferedIOBase,
        map_location: str | torch.device | None = None,
    ) -> FractionalTSModel:
        """Rebuild a model written by :meth:`save`; predictions are bit-identical.

        Raises:
            ValueError: the file is not a FractionalTSModel checkpoint, has another format
                version, or its settings do not match its tensors.
            FileNotFoundError: no such file.
        """
        obj = load_envelope(
            path,
            format=CHECKPOINT_FORMAT,
            version=CHECKPOINT_VERSION,
            what="a FractionalTSModel checkpoint",
            hint="write one with model.save()",
            map_location=map_location,
        )
        settings = dict(obj["settings"])
        state = obj["state_dict"]
        # α comes from the state; the midpoint avoids a saturated sigmoid landing on a bound.
        settings["alpha"] = 0.5 * sum(settings["alpha_bounds"])
        try:
            model = cls(**settings)
            ref = state["gl.raw_alpha"]
            model.to(dtype=ref.dtype, device=ref.device)
            # Files written before the operating point existed have none: zeros.
            state = {"u_offset": model.u_offset, "y_offset": model.y_offset, **state}
            model.load_state_dict(state)
        except (RuntimeError, TypeError, ValueError, KeyError) as err:
            raise ValueError(
                f"{path}: the checkpoint's settings do not match its tensors (a file edited or "
                f"written by another configuration?): {err}"
            ) from err
        model.signals = obj.get("signals")
        return model
