"""Every setting of :func:`~torchfuzzy.identification.identify`, declared once.

Each field of :class:`Settings` carries its default, its kind (which checks it and parses it from
the command line), its stage group and its help text. :func:`identify`'s keywords, its validation,
the ``torchfuzzy fit`` flags and :class:`FractionalTSRegressor`'s ``get_params``/``set_params``
are all derived from these declarations, so adding or changing a setting is one edit here.

Validation is pure: :class:`Settings` checks and normalises the values it is given (tuples for
sequences, floats for reals) and never changes them afterwards; limits that depend on the data
(the largest rule count the rows can support) are resolved into a separate :class:`Resolved`.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import MISSING, asdict, dataclass, field, fields
from typing import Any

from .._checks import check_int, check_option, check_real

__all__ = ["AUTO", "FOCUSES", "GROUPS", "SOLVER_NAMES", "Resolved", "Settings", "setting_fields"]

# Names only: the implementations live in `solvers.SOLVERS` and `pipeline.STAGES`; a test keeps
# these and the registries equal.
SOLVER_NAMES = ("lm", "adam", "lbfgs")
FOCUSES = ("prediction", "simulation")
RULE_SCORES = ("free_run", "one_step")
OFFSETS = ("auto", "mean", "none")
# "none" plus the bases of torchfuzzy.features.BASES (names only: no torch import here), plus
# "auto"; a test keeps them equal.
INPUT_FEATURES = ("none", "poly", "partition", "auto")
GROUPS = {
    "structure": "model structure",
    "rules": "rules (SKFCM)",
    "prediction": "prediction stage (one-step cost)",
    "simulation": "simulation stage (free-run cost)",
    "stopping": "stopping",
    "solver": "solvers",
}


# -- kinds: how a value is checked and read from text ------------------------------------------
class _Kind:
    metavar: str | None = None

    def check(self, name: str, value: Any) -> Any:
        raise NotImplementedError

    def parse(self, text: str) -> Any:
        raise NotImplementedError

    def describe(self) -> str:
        return ""

    def _parsed(self, text: str, convert: Callable[[str], Any], expected: str) -> Any:
        try:
            value = convert(text)
            return self.check("value", value)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None


AUTO = "auto"
# A rule count grown on the held-out free run is kept to at least this many fitted rows per
# consequent parameter: more rules can fit a short held-out tail and still fail beyond it.
ROWS_PER_PARAMETER = 10


@dataclass(frozen=True)
class Int(_Kind):
    minimum: int = 0
    optional: bool = False
    auto: bool = False

    @property
    def metavar(self) -> str:  # type: ignore[override]
        return "|".join(["auto"] * self.auto + ["N"] + ["none"] * self.optional)

    def check(self, name: str, value: Any) -> Any:
        if self.auto and value == AUTO:
            return value
        if self.auto and isinstance(value, str):
            raise ValueError(f"{name} must be {self.describe()}, got {value!r}")
        return check_int(value, name, self.minimum, allow_none=self.optional)

    def parse(self, text: str) -> Any:
        if self.optional and text.lower() == "none":
            return None
        if self.auto and text == AUTO:
            return text
        return self._parsed(text, int, self.describe())

    def describe(self) -> str:
        words = ["'auto'"] * self.auto + ["'none'"] * self.optional
        return " or ".join([*words, f"an integer >= {self.minimum}"])


@dataclass(frozen=True)
class Real(_Kind):
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = True
    auto: bool = False
    metavar: str = "X"

    def check(self, name: str, value: Any) -> Any:
        if self.auto and value == AUTO:
            return value
        if self.auto and isinstance(value, str):
            raise ValueError(f"{name} must be 'auto' or a real number, got {value!r}")
        return check_real(
            value,
            name,
            low=self.low,
            high=self.high,
            low_open=self.low_open,
            high_open=self.high_open,
        )

    def parse(self, text: str) -> Any:
        if self.auto and text == AUTO:
            return text
        return self._parsed(text, float, self.describe())

    def describe(self) -> str:
        lb = "(" if self.low_open else "["
        rb = ")" if self.high_open else "]"
        return f"a number in {lb}{self.low}, {self.high}{rb}"


@dataclass(frozen=True)
class Flag(_Kind):
    auto: bool = False

    @property
    def metavar(self) -> str | None:  # type: ignore[override]
        return "auto|yes|no" if self.auto else None

    def check(self, name: str, value: Any) -> Any:
        if self.auto and value == AUTO:
            return value
        if not isinstance(value, bool):
            expected = "'auto', True or False" if self.auto else "True or False"
            raise TypeError(f"{name} must be {expected}, got {type(value).__name__} {value!r}")
        return value

    def parse(self, text: str) -> Any:  # the CLI's form of an "auto" flag (--bias auto|yes|no)
        words = {AUTO: AUTO, "yes": True, "true": True, "on": True, "no": False,
                 "false": False, "off": False}
        if text.lower() not in words:
            raise argparse.ArgumentTypeError(f"expected auto, yes or no, got {text!r}")
        return words[text.lower()]


@dataclass(frozen=True)
class Choice(_Kind):
    options: tuple[str, ...] = ()

    def check(self, name: str, value: Any) -> str:
        return check_option(value, self.options, name)

    def parse(self, text: str) -> str:
        return self._parsed(text, str, "one of " + ", ".join(self.options))


@dataclass(frozen=True)
class PerInput(_Kind):
    """An int shared by every input, or one int per input (checked against the data later)."""

    minimum: int = 0
    auto: bool = True
    metavar: str = "auto|N[,N…]"

    def check(self, name: str, value: Any) -> int | str | tuple[int, ...]:
        if self.auto and value == AUTO:
            return value
        if isinstance(value, int) and not isinstance(value, bool):
            return check_int(value, name, self.minimum)
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            raise TypeError(f"{name} must be an int or a sequence of ints, got {value!r}")
        return tuple(check_int(v, f"{name} entries", self.minimum) for v in value)

    def parse(self, text: str) -> int | str | tuple[int, ...]:
        if self.auto and text == AUTO:
            return text

        def convert(t: str) -> int | tuple[int, ...]:
            values = [int(c) for c in t.split(",")]
            return values[0] if len(values) == 1 else tuple(values)

        return self._parsed(
            text, convert, f"an integer >= {self.minimum} or a comma list (one per input)"
        )


@dataclass(frozen=True)
class RuleCount(_Kind):
    metavar: str = "auto|N"

    def check(self, name: str, value: Any) -> int | str:
        if value == "auto":
            return value
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be 'auto' or an int >= 1, got {value!r}")
        return value

    def parse(self, text: str) -> int | str:
        return self._parsed(text, lambda t: t if t == "auto" else int(t), "'auto' or N >= 1")


@dataclass(frozen=True)
class Bounds(_Kind):
    """An open interval (lo, hi) with lo < hi, both finite."""

    metavar: str = "LO,HI"

    def check(self, name: str, value: Any) -> tuple[float, float]:
        try:
            lo, hi = value
        except (TypeError, ValueError):
            raise TypeError(f"{name} must be a pair (lo, hi), got {value!r}") from None
        lo, hi = check_real(lo, f"{name}[0]"), check_real(hi, f"{name}[1]")
        if not lo < hi:
            raise ValueError(f"{name} must have lo < hi, got ({lo}, {hi})")
        return lo, hi

    def parse(self, text: str) -> tuple[float, float]:
        return self._parsed(text, lambda t: tuple(float(c) for c in t.split(",")), "LO,HI")


@dataclass(frozen=True)
class Columns(_Kind):
    """``None`` (all) or a non-empty sequence of distinct column indices; with ``auto``, also
    ``"auto"``."""

    auto: bool = False

    @property
    def metavar(self) -> str:  # type: ignore[override]
        return "auto|all|I[,I…]" if self.auto else "all|I[,I…]"

    def check(self, name: str, value: Any) -> tuple[int, ...] | str | None:
        if value is None or (self.auto and value == AUTO):
            return value
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or not value:
            expected = "'auto', None" if self.auto else "None"
            raise TypeError(
                f"{name} must be {expected} or a non-empty sequence of ints, got {value!r}"
            )
        return tuple(check_int(v, f"{name} entries", 0) for v in value)

    def parse(self, text: str) -> tuple[int, ...] | str | None:
        if text.lower() in ("none", "all"):
            return None
        if self.auto and text.lower() == AUTO:
            return AUTO
        return self._parsed(text, lambda t: tuple(int(c) for c in t.split(",")), "I[,I…]")


def _setting(default: Any, kind: _Kind, group: str, help: str, *, cli: bool = True) -> Any:
    return field(default=default, metadata={"kind": kind, "group": group, "help": help, "cli": cli})


# -- the declaration ---------------------------------------------------------------------------
@dataclass
class Settings:
    """The settings of one identification (see each field's help, or ``torchfuzzy fit --help``).

    Constructing one checks and normalises every value; an unknown name in
    :meth:`from_keywords` lists the valid ones.
    """

    # model structure
    na: int | str = _setting(
        AUTO,
        Int(0, auto=True),
        "structure",
        "output lags Δ^α y(k-1..k-na); 'auto' searches 1..max_order on the held-out free run "
        "of the one-rule model and, where several rules pay (and no recording has more than "
        "16384 fitted rows), also gives the two best smaller structures (orders <= 3) a rule "
        "base, kept only if it lowers the held-out free-run error by 2 %",
    )
    nb: int | str | tuple[int, ...] = _setting(
        AUTO, PerInput(0), "structure", "input lags: 'auto', one value, or one per input"
    )
    nk: int | str | tuple[int, ...] = _setting(
        AUTO,
        PerInput(0),
        "structure",
        "input delay: 'auto' (0..max_delay), one value, or one per input; 0 is feed-through",
    )
    offset: str = _setting(
        "mean",
        Choice(OFFSETS),
        "structure",
        "operating point the model works around: 'mean' (the training means of each input and "
        "of the output: the fit does not depend on where the units put zero), 'none' (the "
        "paper's model, which has no DC path for α > 0), or 'auto' (the training means, or the "
        "units' zero where it lowers the held-out free-run error of the structure search by "
        "2 %: it can be physical, 0 V = off, a recording from rest, and the model then depends "
        "on it)",
    )
    input_features: str = _setting(
        AUTO,
        Choice(INPUT_FEATURES),
        "structure",
        "static basis of each input before Δ^α (fractional Hammerstein): 'none' (the paper's "
        "φ), 'poly' (u, u², …, u^feature_degree), 'partition' (u·μ_i(u), feature_sets Gaussian "
        "sets over the input's range), or 'auto' (a basis is kept only if it lowers the "
        "held-out free-run error of the structure search by 2 %, and, with rules='auto' and no "
        "recording of more than 16384 fitted rows, its rule base also that of the rule base "
        "without it; otherwise the model is the paper's φ)",
    )
    feature_degree: int = _setting(
        3, Int(1), "structure", "highest power of input_features='poly'"
    )
    feature_sets: int | str = _setting(
        AUTO,
        Int(2, auto=True),
        "structure",
        "number of sets of input_features='partition'; 'auto' starts at 3 and, where the "
        "structure search keeps the partition (or, with input_features='auto', where 3 sets "
        "score below the cubic by less than the margin), tries 5 and then 7 at its orders "
        "(those the data allow), each kept only if it lowers the held-out free-run error by 2 %",
    )
    output_products: bool | str = _setting(
        AUTO,
        Flag(auto=True),
        "structure",
        "the products Δ^α y(k-i) Δ^α y(k-j), i <= j <= na, in every rule's consequent (a "
        "bilinear feedback the paper's linear consequents lack); 'auto' gives them to the small "
        "structures (na, nb <= 3) and the chosen one, profiles α with one rule, and keeps the "
        "best one only if it lowers the held-out free-run error by 2 % against its own orders "
        "without them and, with its rules, against the rule base without them (with "
        "rules='auto', an operating point (not the units' zero) and no recording of more than "
        "16384 fitted rows; otherwise no products)",
    )
    input_products: bool | str = _setting(
        AUTO,
        Flag(auto=True),
        "structure",
        "the products Δ^α u(k-i) Δ^α u(k-j) of each input's (or feature's) own lags in every "
        "rule's consequent (a static nonlinearity after Δ^α, such as (Δ^α u)²; nothing feeds "
        "back); 'auto' compares them after the output products, as those are compared",
    )
    max_order: int = _setting(10, Int(1), "structure", "largest na and nb an 'auto' search tries")
    max_delay: int = _setting(3, Int(0), "structure", "largest delay an 'auto' nk search tries")
    alpha0: float | str = _setting(
        AUTO,
        Real(auto=True),
        "structure",
        "initial fractional order, strictly inside alpha_bounds; 'auto' takes the best point "
        "of the held-out free-run profile of the one-rule model",
    )
    alpha_bounds: tuple[float, float] = _setting(
        (0.0, 1.5), Bounds(), "structure", "the open interval α lives in"
    )
    learn_alpha: bool = _setting(
        True, Flag(), "structure", "estimate α (off: α = alpha0, a known order)"
    )
    bias: bool | str = _setting(
        AUTO,
        Flag(auto=True),
        "structure",
        "a constant term in every rule, a DC path outside Δ^α (its equilibrium need not lie on "
        "the operating point); 'auto' keeps it only if it lowers the held-out free-run error of "
        "the structure search by 2 %, then, where several rules pay (and no recording has more "
        "than 16384 fitted rows), gives the chosen structure's rule base the other choice too, "
        "kept only if that lowers the held-out free-run error by 2 % (local affine models)",
    )
    antecedent: tuple[int, ...] | str | None = _setting(
        AUTO,
        Columns(auto=True),
        "structure",
        "φ columns that schedule the rules ('all' or None: every column, the paper's); 'auto' "
        "also tries Δ^α y(k-1), the first lag of each input, and both, and keeps one only if "
        "its rule base lowers the held-out free-run error by 2 %",
    )
    per_dimension_width: bool = _setting(
        False, Flag(), "structure", "one width per rule and antecedent dimension"
    )
    # rules
    rules: int | str = _setting(
        "auto", RuleCount(), "rules", "number of rules, or 'auto' (SKFCM scored on held-out data)"
    )
    max_rules: int = _setting(20, Int(1), "rules", "cap of the automatic rule count")
    rule_score: str = _setting(
        "free_run",
        Choice(RULE_SCORES),
        "rules",
        "what an automatic rule count is scored by on the held-out rows: 'free_run' (grown "
        "from one rule, kept only if the free run improves) or 'one_step' (the paper)",
    )
    delta: float = _setting(
        1.0, Real(0.0, low_open=True), "rules", "candidate-centre distance threshold (std units)"
    )
    alpha_w: float = _setting(
        0.5, Real(0.0, 1.0, low_open=True), "rules", "candidate-centre weight decay"
    )
    learn_centers: bool = _setting(False, Flag(), "rules", "refine the centres too")
    holdout: float = _setting(
        0.25,
        Real(0.0, 1.0, low_open=True),
        "rules",
        "fraction of the training rows (the last ones) held out to score rule counts and keep "
        "each stage's best iterate",
    )
    ridge: float = _setting(1e-8, Real(0.0), "rules", "relative ridge of the least-squares solve")
    stable_rules: bool = _setting(
        True,
        Flag(),
        "rules",
        "with rule_score='free_run' and in the guard, refuse a rule base of several rules one of "
        "whose local models is unstable on its own (it takes over, and explodes, on input levels "
        "the training data never reached)",
    )
    guard: bool = _setting(
        True,
        Flag(),
        "rules",
        "keep a stage only if it lowers the held-out free-run error, and never return a model "
        "worse there than the one-rule fractional ARX of the chosen structure",
    )
    # prediction stage
    focus: str = _setting(
        "simulation",
        Choice(FOCUSES),
        "prediction",
        "'prediction' (one-step cost, the paper) or 'simulation' (then a free-run refinement)",
    )
    solver: str = _setting(
        "lm", Choice(SOLVER_NAMES), "prediction", "solver of the prediction stage"
    )
    max_iter: int = _setting(50, Int(0), "prediction", "iteration cap of the prediction stage")
    # simulation stage
    sim_solver: str = _setting(
        "lm", Choice(SOLVER_NAMES), "simulation", "solver of the simulation stage"
    )
    sim_max_iter: int = _setting(
        30, Int(0), "simulation", "iteration cap of the simulation stage"
    )
    refit: bool = _setting(
        False,
        Flag(),
        "simulation",
        "after every choice, refine α, the widths and θ on the free-run error of all the "
        "training rows, fitted and held out, until Levenberg–Marquardt converges (the "
        "output-error estimate: on known structures α's spread narrowed by 37–56 %, and its "
        "standard error then describes it, BENCHMARKS.md); refused where a local model turns "
        "unstable. Nothing held out judges it, so it is off by default: for a known structure "
        "and an order to estimate",
    )
    separate_orders: bool = _setting(
        False,
        Flag(),
        "simulation",
        "after the simulation stage, give the output and each input its own order (α_y, "
        "α_u1, …: non-commensurate, as FOMCON allows), each starting at the fitted α, refined "
        "with the widths and θ on the free-run error; kept only where the held-out free-run "
        "error falls by 2 % and every local model stays stable, else the commensurate model "
        "is returned unchanged. Off by default: on the DaISy recordings it was kept only on the "
        "robot arm, whose test fit it lowered from 96.9 to 96.0 % (BENCHMARKS.md)",
    )
    sim_window: int | str | None = _setting(
        AUTO,
        Int(2, optional=True, auto=True),
        "simulation",
        "fit on overlapping free runs of this many steps in lock-step, each carrying the exact "
        "long memory of its whole measured past, the held-out cost on such windows over the "
        "held-out rows (none: one run over the training data, the held-out rows scored in it); "
        "'auto': none while no experiment has more than 16384 fitted rows, else windows of 512 "
        "steps, at most 32 of them over each experiment's fitted rows and 32 over its held-out "
        "rows, evenly spread, so that the stage's cost stops growing with the length",
    )
    # stopping
    patience: int = _setting(
        3, Int(1), "stopping", "end a stage after this many iterations without a held-out best"
    )
    rel_tol: float = _setting(
        1e-6, Real(0.0), "stopping", "stop when J improves by less than rel_tol·J"
    )
    cost_tol: float = _setting(0.0, Real(0.0), "stopping", "stop when J falls below this")
    # torch optimisers
    lr: float = _setting(1e-2, Real(0.0, low_open=True), "solver", "Adam's learning rate")
    ls_every: int = _setting(
        5, Int(1), "solver", "with adam/lbfgs, refresh θ by least squares every this many steps"
    )
    seed: int = _setting(0, Int(-(2**63)), "solver", "seed of torch's generator for the fit")

    def __post_init__(self) -> None:
        for f in fields(self):
            setattr(self, f.name, f.metadata["kind"].check(f.name, getattr(self, f.name)))
        lo, hi = self.alpha_bounds
        if self.alpha0 != AUTO and not (lo < self.alpha0 < hi):
            raise ValueError(
                f"alpha0={self.alpha0} must lie strictly inside alpha_bounds=({lo}, {hi}); "
                "choose another alpha0 or widen the bounds"
            )

    @classmethod
    def from_keywords(cls, base: Settings | None = None, /, **overrides: Any) -> Settings:
        """``base`` (default: the defaults) with ``overrides``; unknown names are refused."""
        names = [f.name for f in fields(cls)]
        unknown = [k for k in overrides if k not in names]
        if unknown:
            raise TypeError(
                f"unknown setting(s) {', '.join(map(repr, unknown))}; valid names are "
                + ", ".join(names)
            )
        values = {} if base is None else asdict(base)
        return cls(**{**values, **overrides})

    def to_dict(self) -> dict[str, Any]:
        """Plain values (lists for tuples): what checkpoints and ``metrics.json`` hold."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def resolve(self, n_rows: int, n_regressors: int, bias: bool | None = None) -> Resolved:
        """Limits that depend on the data: ``n_rows`` fitted regression rows (all experiments),
        ``n_regressors`` consequent columns per rule (without the bias), and whether the model
        has the bias (default: the setting; ``"auto"`` counts it).

        Raises:
            ValueError: a fixed rule count needs more consequent parameters than there are rows.
        """
        n_theta = n_regressors + int(bool(self.bias if bias is None else bias))
        if self.rules == "auto":
            # Not an error: SKFCM stops earlier in practice; cap it at what the data allow.
            return Resolved(
                max_rules=min(self.max_rules, max(1, n_rows // n_theta)),
                grown_rules=min(self.max_rules, max(1, n_rows // (ROWS_PER_PARAMETER * n_theta))),
            )
        if self.rules * n_theta > n_rows:
            raise ValueError(
                f"rules={self.rules} needs {self.rules * n_theta} consequent parameters but the "
                f"training data give only {n_rows} regression rows; use fewer rules, smaller "
                "orders, or more training data"
            )
        return Resolved(max_rules=self.max_rules, grown_rules=self.max_rules)


@dataclass(frozen=True)
class Resolved:
    """Settings resolved against the data (never written back into :class:`Settings`)."""

    max_rules: int
    grown_rules: int


def setting_fields() -> Iterator[tuple[str, Any, _Kind, str, str]]:
    """``(name, default, kind, group, help)`` of every declared setting, in declaration order."""
    for f in fields(Settings):
        default = f.default if f.default is not MISSING else None
        yield f.name, default, f.metadata["kind"], f.metadata["group"], f.metadata["help"]


def settings_doc() -> str:
    """The settings as an ``Args``-style block, for docstrings generated from the declaration."""
    lines = []
    for name, default, _kind, _group, text in setting_fields():
        lines.append(f"        {name}: {text} (default {default!r}).")
    return "\n".join(lines)
