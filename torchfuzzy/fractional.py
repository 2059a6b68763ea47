"""``GLDifference``: the Grünwald–Letnikov operator as a module with a learnable, bounded order."""

from __future__ import annotations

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
        alpha_bounds: tuple[float, float] = (0.0, 1.5),
        learn_alpha: bool = True,
        h: float = 1.0,
        memory: int | None = None,
        method: str = "auto",
    ) -> None:
        super().__init__()
        check_int(channels, "channels", 1, allow_none=True)
        if not h > 0:
            raise ValueError(f"h (the sampling time) must be positive, got {h!r}")
        check_int(memory, "memory", 1, allow_none=True)
        self.channels = channels
        self.h = float(h)
        self.memory = memory
        self.method = check_option(method, GL_METHODS, "method")
        self.alpha_constraint = Interval(*alpha_bounds)
        shape = () if channels is None else (channels,)
        self.raw_alpha = nn.Parameter(
            torch.zeros(shape, dtype=torch.float64), requires_grad=learn_alpha
        )
        self.alpha = alpha

    @property
    def alpha(self) -> Tensor:
        """The order, inside ``alpha_bounds``; shape ``()`` or ``(channels,)``."""
        return self.alpha_constraint.transform(self.raw_alpha)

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

    def weights(self, n: int) -> Tensor:
        """The first ``n`` GL weights of the current α, h^(-α) included.

        Shape: ``(n,)``, or ``(channels, n)`` with one α per channel.
        """
        alpha = self.alpha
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

    def difference(self, x: Tensor) -> Tensor:
        """:meth:`forward` without the input checks, for inner loops (x already ``(B, T, C)``)."""
        return _gl_difference(
            x, self.alpha, dim=1, h=self.h, memory=self.memory, method=self.method
        )

    def extra_repr(self) -> str:
        alpha = self.alpha.detach().cpu().tolist()
        return (
            f"alpha={alpha}, alpha_bounds={self.alpha_bounds}, channels={self.channels}, "
            f"h={self.h}, memory={self.memory}, method={self.method!r}"
        )
