"""Export a fitted model for use without the training code (``torch.export``).

:class:`OneStepPredictor` and :class:`FreeRunSimulator` are small ``nn.Module`` wrappers whose
``forward`` runs the model's unchecked inner path: :meth:`FractionalTSModel.forward` and
:meth:`~FractionalTSModel.simulate` validate their inputs with data-dependent Python tests
(``bool(tensor)``, ``.item()``), which ``torch.export`` cannot trace. Validate the data before
calling an exported program; it trusts what it gets.

- :func:`export_predictor` — one-step prediction, batch size and length free (``dynamic=True``)
  or fixed to the example's (``dynamic=False``, the model's own code, bit-identical).
- :func:`export_simulator` — the free run, with horizon and warm-up lengths fixed to the
  example's: the recursion is a Python loop over time, so the exported graph holds one unrolled
  copy of the step per sample (a few thousand nodes for a few hundred steps, and about a second
  of export per hundred steps). The divergence check is left out (it raises from Python).

Save and reload with ``torch.export.save`` / ``torch.export.load``; call
``program.module()(u, y)``.

Shape:
    u ``(batch, time, n_inputs)``, y ``(batch, time, 1)`` — already promoted, in the model's
    device; the predictor returns ``(batch, time - max_lag, 1)``, the simulator
    ``(batch, horizon, 1)`` (as the model does).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ._checks import as_btc
from .model import FractionalTSModel, NotFittedError
from .regressors import lag_regressor
from .simulate import free_run

__all__ = [
    "FreeRunSimulator",
    "OneStepPredictor",
    "export_predictor",
    "export_simulator",
    "min_dynamic_length",
]


def _require_fitted(model: FractionalTSModel) -> None:
    if not isinstance(model, FractionalTSModel):
        raise TypeError(f"model must be a FractionalTSModel, got {type(model).__name__}")
    if model.scheduler is None or model.consequent is None:
        raise NotFittedError(
            "the model has no rules yet: fit it (torchfuzzy.identify) or call set_rules before "
            "exporting it"
        )


class OneStepPredictor(nn.Module):
    """One-step-ahead prediction ŷ(k) of a fitted model, without input checks (exportable).

    Args:
        model: a fitted :class:`FractionalTSModel` (held, not copied).
        dynamic: compute the GL sums with an FFT of length 2·T, which ``torch.export`` can keep
            symbolic in T; ``False`` runs the model's own regressor code (its FFT length is a
            Python function of T, so the export fixes T), bit-identical to ``model(u, y)``.
            Both are exact linear convolutions; they differ by rounding only (~1e-16 relative).

    Shape:
        see the module docstring.
    """

    def __init__(self, model: FractionalTSModel, *, dynamic: bool = True) -> None:
        super().__init__()
        _require_fitted(model)
        self.model = model
        self.dynamic = bool(dynamic)

    def _regressors(self, u: Tensor, y: Tensor) -> Tensor:
        m = self.model
        if not self.dynamic:
            return m._regressors(u, y)
        x = torch.cat([y, m._lift(u)], dim=-1)
        T = x.shape[1]
        w = m.gl.weights(T).to(x.dtype)
        if m.gl.memory is not None:
            w = w * (torch.arange(T, device=x.device) < m.gl.memory).to(x.dtype)
        n = 2 * T  # >= 2T - 1: a linear, not circular, convolution
        wf = torch.fft.rfft(w, n=n)  # (F,), or (channels, F) with separate orders
        spectrum = torch.fft.rfft(x, n=n, dim=1) * (wf[None, :, None] if wf.ndim == 1 else wf.T)
        d = torch.fft.irfft(spectrum, n=n, dim=1)[:, :T]
        return m._with_products(
            lag_regressor(d[..., :1], d[..., 1:], m.na, m._channel_nb, m._channel_nk)
        )

    def forward(self, u: Tensor, y: Tensor) -> Tensor:
        """ŷ(k) for k = max_lag … T-1, aligned with ``y[:, max_lag:]`` (paper eq 13)."""
        m = self.model
        u, y = m._deviations(u, y)
        phi = self._regressors(u, y)
        return m.consequent(phi, m.scheduler(m._standardise(phi))) + m.y_offset.to(phi.dtype)


class FreeRunSimulator(nn.Module):
    """Free-run simulation of a fitted model from a measured warm-up, without checks.

    ``forward(u, y_init, u_init)`` equals ``model.simulate(u, y_init, u_init)`` bit for bit,
    except that divergence is not detected (a diverging run returns large or non-finite values).

    Args:
        model: a fitted :class:`FractionalTSModel` (held, not copied).
        block_size: as in :meth:`FractionalTSModel.simulate`.

    Shape:
        u ``(batch, horizon, n_inputs)``, y_init ``(batch, T0, 1)``, u_init
        ``(batch, T0, n_inputs)`` with T0 >= max_lag; returns ``(batch, horizon, 1)``.
    """

    def __init__(self, model: FractionalTSModel, *, block_size: int | None = None) -> None:
        super().__init__()
        _require_fitted(model)
        self.model = model
        self.block_size = block_size

    def forward(self, u: Tensor, y_init: Tensor, u_init: Tensor) -> Tensor:
        dtype = torch.promote_types(u.dtype, y_init.dtype)
        m = self.model
        u_init, y_init = m._deviations(u_init.to(dtype), y_init.to(dtype))
        y_sim = free_run(
            m,
            m._deviations(u.to(dtype))[0],
            y_init=y_init,
            u_init=u_init,
            block_size=self.block_size,
            check=False,
        )
        return y_sim + m.y_offset.to(dtype)


def min_dynamic_length(model: FractionalTSModel) -> int:
    """The shortest sequence a dynamic :func:`export_predictor` program accepts.

    ``torch.export`` specialises a dimension of size 0 or 1 (broadcasting differs there), so a
    symbolic length T is only valid where no size derived from it can be 1: the output and φ have
    T - max_lag samples, the GL weights' cumulative product T - 1 factors. Hence
    T >= max(max_lag, 1) + 2.
    """
    return max(model.max_lag, 1) + 2


def export_predictor(
    model: FractionalTSModel,
    example_u: Tensor,
    example_y: Tensor,
    *,
    dynamic: bool = True,
) -> torch.export.ExportedProgram:
    """``torch.export`` the one-step predictor of a fitted model.

    Args:
        model: a fitted :class:`FractionalTSModel`; its device is where the program runs.
        example_u, example_y: example data (any length > max_lag; ``(time,)`` etc. promoted),
            in the dtype the program will be called with.
        dynamic: batch size and length free (at least :func:`min_dynamic_length` samples);
            with ``False`` both are fixed to the example's and the output is bit-identical to
            ``model(u, y)``.

    Returns:
        The exported program; ``program.module()(u, y)`` returns ŷ ``(batch, T - max_lag, 1)``.

    Raises:
        NotFittedError: the model has no rules.
        TypeError, ValueError: example data the model would reject (the message says why).
    """
    _require_fitted(model)
    u, y = model._validated(example_u, example_y)
    u, y = u.to(model.device), y.to(model.device)
    predictor = OneStepPredictor(model, dynamic=dynamic)
    if not dynamic:
        return torch.export.export(predictor, (u, y))
    if u.shape[0] == 1:
        # torch.export specialises a size-1 dimension; an example of batch 2 keeps it symbolic.
        u, y = u.expand(2, -1, -1), y.expand(2, -1, -1)
    batch = torch.export.Dim("batch")
    length = torch.export.Dim("time", min=min_dynamic_length(model))
    if u.shape[1] < length.min:
        raise ValueError(
            f"the example must have at least {length.min} samples for a dynamic "
            f"export, got {u.shape[1]}"
        )
    shapes = {"u": {0: batch, 1: length}, "y": {0: batch, 1: length}}
    return torch.export.export(predictor, (u, y), dynamic_shapes=shapes)


def export_simulator(
    model: FractionalTSModel,
    example_u: Tensor,
    example_y_init: Tensor,
    example_u_init: Tensor,
    *,
    block_size: int | None = None,
) -> torch.export.ExportedProgram:
    """``torch.export`` the free run from a measured warm-up (shapes fixed to the example's).

    Args:
        model: a fitted :class:`FractionalTSModel`.
        example_u: future inputs ``(batch, horizon, n_inputs)`` (or promotable).
        example_y_init, example_u_init: the warm-up, at least ``max_lag`` samples.
        block_size: as in :meth:`FractionalTSModel.simulate`.

    Returns:
        The exported program; ``program.module()(u, y_init, u_init)`` returns ŷ
        ``(batch, horizon, 1)``, bit-identical to ``model.simulate`` but without the divergence
        check. Export time and graph size grow linearly with the horizon (the loop is unrolled).

    Raises:
        NotFittedError: the model has no rules.
        TypeError, ValueError: example data the model would reject.
    """
    _require_fitted(model)
    u = as_btc(example_u, "example_u")
    u_w, y_w = model._validated(
        example_u_init, example_y_init, "example_u_init", "example_y_init", min_length=model.max_lag
    )
    if u.shape[-1] != model.n_inputs or u.shape[0] != u_w.shape[0] or u.shape[1] < 1:
        raise ValueError(
            f"example_u must have shape (batch={u_w.shape[0]}, horizon >= 1, "
            f"n_inputs={model.n_inputs}), got {tuple(u.shape)}"
        )
    args = (u.to(model.device), y_w.to(model.device), u_w.to(model.device))
    return torch.export.export(FreeRunSimulator(model, block_size=block_size), args)
