"""``GLDifference``: the Grünwald–Letnikov operator as a module with a learnable, bounded order."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from ._checks import as_btc, check_int, check_option
from .constraints import Interval
from .functional import GL_METHODS, _gl_difference, _weights

__all__ = ["GLDifference"]


class GLDifference(nn.Module):
    """Δ^α along time for every channel, with α a learnable parameter (paper eqs 1–5).

    α is stored raw (``raw_alpha``) and mapped into ``alpha_bounds`` by a scaled sigmoid, so no
    optimiser step can leave the bounds; read and assign it through :attr:`alpha`.

    Args:
        alpha: initial order, strictly inside ``alpha_bounds``; a float, or one value per channel.
        channels: ``None`` (default) shares one commensurate α by all channels (the paper);
            an int gives each of that many channels its own α.
        groups: the order each channel uses, one index per channel (``channels`` is then
            ``len(groups)``, or must equal it): channels of one group share an order, such as
            the features of one input; the indices must be 0 … n_orders - 1, each used.
        alpha_bounds: the open interval α lives in (default ``(0, 1.5)``).
        learn_alpha: ``False`` freezes α (``raw_alpha.requires_grad = False``).
        h: sampling time (the output is scaled by h^(-α)).
        memory: short-memory window L, or ``None`` for the exact whole-past sum.
        method: ``"auto"``, ``"direct"`` or ``"fft"`` (see :func:`torchfuzzy.gl_difference`).

    Shape:
        input ``(batch, time, channels)``; ``(time,)`` and ``(time, channels)`` are promoted.
        Output ``(batch, time, channels)``.

    Raises:
        ValueError: α outside its bounds, bad bounds, h <= 0, memory < 1, unknown method, or an
            input with the wrong number of channels or non-finite values.
    """

    def __init__(
        self,
        alpha: float | Tensor = 0.5,
        *,
        channels: int | None = None,
        groups: Sequence[int] | None = None,
        alpha_bounds: tuple[float, float] = (0.0, 1.5),
        learn_alpha: bool = True,
        h: float = 1.0,
        memory: int | None = None,
        method: str = "auto",
    ) -> None:
        super().__init__()
        check_int(channels, "channels", 1, allow_none=True)
        if groups is not None:
            groups = tuple(int(g) for g in groups)
            if channels is not None and channels != len(groups):
                raise ValueError(
                    f"groups gives {len(groups)} channels and channels is {channels}: give one "
                    "of them, or the same count"
                )
            if not groups or sorted(set(groups)) != list(range(max(groups) + 1)):
                raise ValueError(
                    "groups must give each channel the index of its order, 0 … n_orders - 1, "
                    f"each order used by some channel, got {groups!r}"
                )
            channels = len(groups)
        elif channels is not None:
            groups = tuple(range(channels))
        if not h > 0:
            raise ValueError(f"h (the sampling time) must be positive, got {h!r}")
        check_int(memory, "memory", 1, allow_none=True)
        self.channels = channels
        self.groups = groups
        # channel -> its order, for the gather (not saved: the constructor rebuilds it)
        self.register_buffer(
            "_group_index",
            None if groups is None else torch.tensor(groups, dtype=torch.long),
            persistent=False,
        )
        self.h = float(h)
        self.memory = memory
        self.method = check_option(method, GL_METHODS, "method")
        self.alpha_constraint = Interval(*alpha_bounds)
        shape = () if groups is None else (max(groups) + 1,)
        self.raw_alpha = nn.Parameter(
            torch.zeros(shape, dtype=torch.float64), requires_grad=learn_alpha
        )
        self.alpha = alpha

    @property
    def alpha(self) -> Tensor:
        """The orders, inside ``alpha_bounds``; shape ``()`` (shared) or ``(n_orders,)``."""
        return self.alpha_constraint.transform(self.raw_alpha)

    @property
    def n_orders(self) -> int:
        """How many distinct orders there are (1: the commensurate order)."""
        return 1 if self.groups is None else max(self.groups) + 1

    @property
    def channel_alpha(self) -> Tensor:
        """Each channel's order: ``()`` when shared, else ``(channels,)`` (differentiable)."""
        alpha = self.alpha
        return alpha if self._group_index is None else alpha[self._group_index]

    @alpha.setter
    def alpha(self, value: float | Tensor) -> None:
        value_t = torch.as_tensor(value, dtype=self.raw_alpha.dtype, device=self.raw_alpha.device)
        value_t = value_t.expand(self.raw_alpha.shape) if value_t.ndim == 0 else value_t
        if value_t.shape != self.raw_alpha.shape:
            raise ValueError(
                f"alpha must be a scalar or have shape {tuple(self.raw_alpha.shape)}, got "
                f"{tuple(value_t.shape)}"
            )
        try:
            raw = self.alpha_constraint.inverse_transform(value_t)
        except ValueError as err:
            raise ValueError(f"alpha: {err}; widen alpha_bounds or choose another alpha") from None
        with torch.no_grad():
            self.raw_alpha.copy_(raw)

    @property
    def alpha_bounds(self) -> tuple[float, float]:
        return (self.alpha_constraint.lower, self.alpha_constraint.upper)

    def weights(self, n: int, channel: int | None = None) -> Tensor:
        """The first ``n`` GL weights of the current α, h^(-α) included.

        Shape: ``(n,)``, or ``(channels, n)`` with one α per channel; with ``channel``, that
        channel's ``(n,)`` (the shared order's for a shared one).
        """
        alpha = self.channel_alpha
        if channel is not None and alpha.ndim:
            alpha = alpha[channel]
        w = _weights(alpha, n)
        if self.h != 1.0:
            w = (
                w
                * torch.pow(torch.as_tensor(self.h, dtype=w.dtype, device=w.device), -alpha)[
                    ..., None
                ]
            )
        return w

    def forward(self, x: Tensor) -> Tensor:
        x = as_btc(x, "x", channels=self.channels)
        return self.difference(x)

    def difference(self, x: Tensor, channels: slice | None = None) -> Tensor:
        """:meth:`forward` without the input checks, for inner loops (x already ``(B, T, C)``);
        ``channels``: x holds only those of the channels (their own orders apply)."""
        return _gl_difference(
            x, self.orders_of(channels), dim=1, h=self.h, memory=self.memory, method=self.method
        )

    def orders_of(self, channels: slice | None = None) -> Tensor:
        """The order of each of ``channels`` (all: ``None``), ``()`` when shared."""
        alpha = self.channel_alpha
        return alpha if channels is None or not alpha.ndim else alpha[channels]

    def extra_repr(self) -> str:
        alpha = self.alpha.detach().cpu().tolist()
        return (
            f"alpha={alpha}, alpha_bounds={self.alpha_bounds}, channels={self.channels}, "
            f"{'' if self.groups is None else f'groups={self.groups}, '}"
            f"h={self.h}, memory={self.memory}, method={self.method!r}"
        )
