"""The per-step inner loops of the three recursions of :mod:`torchfuzzy._recursion`: each
factory takes a recursion's preallocated buffers and returns ``steps(start, stop)``, which runs
the time steps ``start <= k < stop`` of one block in place (the far past is already in the
buffers; everything vectorised stays with the caller).

A step is a few products on vectors of a handful to a few hundred entries, so for one experiment
its cost is the per-call overhead, not the arithmetic: a torch op costs some 5–10 µs of dispatch
on a CPU, a numpy call on a view of the same memory about 1 µs, a Python float operation some
50 ns. A single experiment's forward and adjoint steps on the CPU therefore run on numpy views
of the torch buffers, the softmax and the lag updates in Python floats (about 5 µs a step
against 30). With more rows (experiments, or the tangents of ``jacfwd``) a step's array calls
cost as much in numpy as in torch, and the torch ops run, as they do on every other device: both
write the same buffers, so the results are torch tensors on the input's device either way.

Shape (k is absolute time, h = k - T0 the simulated step; B experiments, R tangents):
    forward: ``ybuf`` ``(B, L - 1 + N)``, L - 1 zeros then y; ``z`` ``(B, N, P + 1)``, the
    differences d after their products with the P - 1 before them, ``(d d, …, d)``; ``out``
    ``(H, B, 2n)``, offset(k) to which the step adds x(k) @ S; ``S`` ``(na (P + 1), 2n)`` or
    ``(B, na (P + 1), 2n)``; ``near`` ``(L,)`` or
    ``(B, L)``, the lags below L oldest first.
    adjoint: ``dbuf`` ``(B, N + L - 1)``, d̄ then L - 1 zeros; ``ybar`` ``(B, N)``; ``far``
    ``(B, H)``; ``gain`` ``(B, H, na)``; ``near`` ``(L,)`` or ``(B, L)``, w_0 first.
    tangent: ``ybuf`` ``(R·B, L - 1 + N)``; ``ddot`` ``(R·B, N)``; ``c`` ``(R, B, H)``; ``gain``
    ``(B, H, na)``; ``near`` ``(L,)`` or ``(R·B, L)``, oldest first.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor

__all__ = ["adjoint_steps", "forward_steps", "tangent_steps"]

Steps = Callable[[int, int], None]

# False runs the torch loops for a single experiment on the CPU too (as on every other device):
# for the tests, and the benchmark's baseline.
NUMPY_ON_CPU = True


def _one_on_numpy(*tensors: Tensor) -> bool:
    """Whether the buffers hold one row (experiment) on the CPU in a dtype numpy has."""
    numpy_dtypes = (torch.float32, torch.float64)
    return (
        NUMPY_ON_CPU
        and tensors[0].shape[0] == 1
        and all(t.device.type == "cpu" and t.dtype in numpy_dtypes for t in tensors)
    )


def _np(t: Tensor) -> np.ndarray:
    """The numpy view of ``t``'s memory (writes go to ``t``)."""
    return t.detach().numpy()


def forward_steps(
    ybuf: Tensor, z: Tensor, out: Tensor, S: Tensor, near: Tensor, T0: int, n: int
) -> Steps:
    """The forward steps: out(k) += x(k) @ S, y(k) = softmax(logits) · local outputs,
    d(k) += Σ_i w_i y(k-i) over the last L samples, and its products d(k) d(k-m), m < P."""
    if _one_on_numpy(ybuf, z, out, S, near):
        return _forward_numpy(ybuf, z, out, S, near, T0, n)
    return _forward_torch(ybuf, z, out, S, near, T0, n)


def adjoint_steps(
    dbuf: Tensor, ybar: Tensor, far: Tensor, gain: Tensor, near: Tensor, T0: int
) -> Steps:
    """The adjoint steps, in reverse time: ȳ(k) = far(k) + Σ_i w_i d̄(k+i) over the next L
    samples, then d̄(k-na..k-1) += gain(k) ȳ(k)."""
    if _one_on_numpy(dbuf, ybar, far, gain, near):
        return _adjoint_numpy(dbuf, ybar, far, gain, near, T0)
    return _adjoint_torch(dbuf, ybar, far, gain, near, T0)


def tangent_steps(
    ybuf: Tensor, ddot: Tensor, c: Tensor, gain: Tensor, near: Tensor, T0: int
) -> Steps:
    """The tangent steps: ẏ(k) = c(k) + gain(k) · ḋ(k-na..k-1), then ḋ(k) += Σ_i w_i ẏ(k-i)
    over the last L samples. Torch ops only: ``jacfwd`` runs one row per tangent and
    experiment, which is no cheaper in numpy (measured: R = 72 tangents of one experiment)."""
    return _tangent_torch(ybuf, ddot, c, gain, near, T0)


# -- torch: any device ---------------------------------------------------------------------------


def _windows(buf: Tensor, first: int, count: int, width: int, step: int = 1) -> tuple[Tensor, ...]:
    """``count`` views ``buf[..., j : j + width]`` (last dim, j = first, first + step, …) of a
    contiguous ``(R, T)`` buffer, made in one call (a view per step costs an op per step)."""
    R, T = buf.shape
    return buf.as_strided((R, count, width), (T, step, 1), buf.storage_offset() + first).unbind(1)


def _forward_torch(
    ybuf: Tensor, z: Tensor, out: Tensor, S: Tensor, near: Tensor, T0: int, n: int
) -> Steps:
    H, B, _ = out.shape
    N, L, width = z.shape[1], near.shape[-1], z.shape[-1]
    na, slots = S.shape[-2] // width, width - 1
    # The views of all steps, made once.
    xs = _windows(z.view(B, width * N), width * (T0 - na), H, width * na, step=width)
    d_slot = z[:, T0:, slots].unbind(1)
    # products[m][h] = d(k) d(k-m) at k = T0 + h, from d(k) and earlier[m][h] = d(k-m)
    products = [z[:, T0:, m].unbind(1) for m in range(slots)]
    earlier = [z[:, T0 - m : N - m, slots].unbind(1) for m in range(slots)]
    y_slot = ybuf[:, L - 1 + T0 :, None, None].unbind(1)
    y_win = _windows(ybuf, T0, H, L)
    out_h = out.unbind(0)
    logit_h = out[..., :n].unsqueeze(2).unbind(0)  # (B, 1, n)
    local_h = out[..., n:].unsqueeze(-1).unbind(0)  # (B, n, 1)
    shared_S, shared_w = S.ndim == 2, near.ndim == 1
    if not shared_S:
        xs = tuple(x[:, None] for x in xs)
        out_h = out[:, :, None].unbind(0)

    def steps(start: int, stop: int) -> None:
        for h in range(start - T0, stop - T0):
            if shared_S:
                out_h[h].addmm_(xs[h], S)
            else:
                out_h[h].baddbmm_(xs[h], S)
            torch.bmm(torch.softmax(logit_h[h], -1), local_h[h], out=y_slot[h])
            if shared_w:
                d_slot[h].addmv_(y_win[h], near)
            else:
                d_slot[h].add_(torch.linalg.vecdot(y_win[h], near))
            for m in range(slots):
                torch.mul(d_slot[h], earlier[m][h], out=products[m][h])

    return steps


def _adjoint_torch(
    dbuf: Tensor, ybar: Tensor, far: Tensor, gain: Tensor, near: Tensor, T0: int
) -> Steps:
    H, na, L = far.shape[1], gain.shape[-1], near.shape[-1]
    d_win = _windows(dbuf, T0, H, L)
    lag_win = _windows(dbuf, T0 - na, H, na)
    yb_slot = ybar[:, T0:].unbind(1)
    yb_col = ybar[:, T0:, None].unbind(1)
    gain_h = gain.unbind(1)
    far_h = far.unbind(1)
    shared_w = near.ndim == 1

    def steps(start: int, stop: int) -> None:
        for h in range(stop - 1 - T0, start - 1 - T0, -1):
            if shared_w:
                torch.addmv(far_h[h], d_win[h], near, out=yb_slot[h])
            else:
                torch.add(far_h[h], torch.linalg.vecdot(d_win[h], near), out=yb_slot[h])
            lag_win[h].addcmul_(gain_h[h], yb_col[h])

    return steps


def _tangent_torch(
    ybuf: Tensor, ddot: Tensor, c: Tensor, gain: Tensor, near: Tensor, T0: int
) -> Steps:
    R, B, H = c.shape
    na, L = gain.shape[-1], near.shape[-1]
    y_slot = ybuf[:, L - 1 + T0 :].view(R, B, H).unbind(2)
    c_h = c.unbind(2)
    y_win = _windows(ybuf, T0, H, L)
    d_slot = ddot[:, T0:].unbind(1)
    lag_win = tuple(v.view(R, B, na) for v in _windows(ddot, T0 - na, H, na))
    gain_h = gain.unbind(1)
    shared_w = near.ndim == 1

    def steps(start: int, stop: int) -> None:
        for h in range(start - T0, stop - T0):
            torch.add(c_h[h], torch.linalg.vecdot(lag_win[h], gain_h[h]), out=y_slot[h])
            if shared_w:
                d_slot[h].addmv_(y_win[h], near)
            else:
                d_slot[h].add_(torch.linalg.vecdot(y_win[h], near))

    return steps


# -- numpy: one experiment on the CPU ----------------------------------------------------------
# Overflow in a diverging run gives inf/nan as torch's ops do, without numpy's warnings; the
# divergence test after each block reports it.


def _forward_numpy(
    ybuf: Tensor, z: Tensor, out: Tensor, S: Tensor, near: Tensor, T0: int, n: int
) -> Steps:
    # torch's view() (not numpy's reshape, which may copy) keeps the writes in the buffers.
    y, zf, o_all = _np(ybuf)[0], _np(z.view(-1)), _np(out)[:, 0]
    S_ = _np(S.reshape(S.shape[-2:]).contiguous())
    near_ = _np(near.reshape(-1).contiguous())
    width = z.shape[-1]
    L, na, slots = near_.shape[0], S.shape[-2] // width, width - 1
    xS = np.empty(2 * n, y.dtype)
    dot, add, exp = np.dot, np.add, math.exp

    def steps(start: int, stop: int) -> None:
        with np.errstate(all="ignore"):
            for k in range(start, stop):
                o = o_all[k - T0]
                dot(zf[width * (k - na) : width * k], S_, out=xS)
                add(o, xS, out=o)
                row = o.tolist()
                m = max(row[:n])
                num = den = 0.0
                for logit, local in zip(row[:n], row[n:]):
                    p = exp(logit - m)
                    den += p
                    num += p * local
                y[L - 1 + k] = num / den
                at = width * k
                d = float(zf[at + slots]) + float(dot(y[k : k + L], near_))
                zf[at + slots] = d
                zf[at] = d * d
                for m in range(1, slots):
                    zf[at + m] = d * float(zf[width * (k - m) + slots])

    return steps


def _adjoint_numpy(
    dbuf: Tensor, ybar: Tensor, far: Tensor, gain: Tensor, near: Tensor, T0: int
) -> Steps:
    db, yb, far_ = _np(dbuf)[0], _np(ybar)[0], _np(far)[0]
    gains = gain[0].tolist()
    near_ = _np(near.reshape(-1).contiguous())
    na, L = gain.shape[-1], near_.shape[0]
    dot = np.dot

    def steps(start: int, stop: int) -> None:
        far_blk = far_[start - T0 : stop - T0].tolist()  # the caller adds the far future first
        with np.errstate(all="ignore"):
            for k in range(stop - 1, start - 1, -1):
                yk = far_blk[k - start] + float(dot(db[k : k + L], near_))
                yb[k] = yk
                j = k - na
                for g in gains[k - T0]:
                    db[j] += g * yk
                    j += 1

    return steps
