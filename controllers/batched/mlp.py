"""The policy and value MLPs of ``S`` agents as stacked tensors (:class:`StackedMLP`), forward
and a written-out backward, in C or in batched torch products, and the choice between the two
(:func:`resolve_mlp`).

Layer ``k`` of all ``2S`` nets (each agent's policy and value net) is one tensor
``(2S, in, out)``, so every layer is one product for all agents. The update is bound by the
hidden layers' products, so nothing else may cost much: the backward is written out
(``∂/∂W_k = h_{k-1}ᵀ g_k``, ``∂/∂h_{k-1} = g_k W_kᵀ``, ``tanh' = 1 - h²``) into preallocated
buffers — no autograd graph and no fresh multi-MB tensors, whose page faults cost as much as the
arithmetic. The forward and backward run in C where that is faster (``mlp="auto"``, the default;
:mod:`controllers._mlp_fast`, for hidden sizes that are multiples of 16): each net in one sweep
of register tiles with the bias, tanh or tanh' applied before a tile is stored, instead of a
batched torch product plus separate passes over multi-MB arrays. The kernels are compiled once
per vector-instruction path (``avx512``, ``avx2``, ``generic``) and the CPU picks the path at run
time (:func:`default_mlp_path`); ``"auto"`` takes them only on the paths of
:data:`C_FASTER_THAN_TORCH` (measured against torch in ``benchmarks/bench_batched_ppo.py``,
figures in ``docs/performance.md``). ``mlp="torch"`` keeps the batched torch products.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th

from plantsim import native
from plantsim.errors import ConfigError

# the stacked MLPs' forward and backward in C (controllers/_mlp_fast.c), built by pip (optional)
_mlp_fast = native.optional("controllers._mlp_fast")

MLP_BACKENDS = ("auto", "c", "torch")
"""How :class:`~controllers.batched.BatchedPPO` runs its networks: ``"c"`` the C kernels (hidden
sizes multiples of 16), ``"torch"`` batched torch products, ``"auto"`` the C kernels where their
instruction-set path is one of :data:`C_FASTER_THAN_TORCH` (and the sizes fit), else torch."""

C_FASTER_THAN_TORCH = frozenset({"avx512", "avx2"})
"""The C kernels' paths (``_mlp_fast.paths()``) on which they train faster than the batched torch
products, by ``benchmarks/bench_batched_ppo.py`` (C and torch in the same run, on a CPU of each
kind; the figures are in ``docs/performance.md``). ``"generic"`` (SSE2 / NEON, 4-float vectors)
is not: on such a CPU ``mlp="auto"`` trains with torch."""

MLP_PATH_ENV = "PLANTSIM_MLP_PATH"
"""Environment variable naming the C kernels' path to use (one of ``_mlp_fast.paths()``) instead
of the fastest this CPU runs: how the tests and the benchmark run every path a CPU has."""

__all__ = [
    "C_FASTER_THAN_TORCH",
    "MLP_BACKENDS",
    "MLP_PATH_ENV",
    "StackedMLP",
    "default_mlp_path",
    "resolve_mlp",
    "resolve_mlp_path",
]


@dataclass
class _Buffers:
    """Activations and their gradients for one batch size ``B`` (reused from call to call)."""

    x: th.Tensor
    """The observations, once per net ``(2S, B, n_x)``."""
    h: list[th.Tensor]
    """Hidden activations ``tanh(b_k + h_{k-1} W_k)`` ``(2S, B, H_k)``."""
    g: list[th.Tensor]
    """Gradients w.r.t. the hidden pre-activations ``(2S, B, H_k)``."""
    out: th.Tensor
    """Head outputs ``(2S, n_u, B)``: rows ``:S`` action means, ``S:`` values (in row 0)."""
    g_out: th.Tensor
    """Gradient w.r.t. ``out`` (rows ``1:`` of the value heads stay 0)."""
    plan: Any = None
    """The C kernels' plan over these buffers and the stack's parameters (``mlp="c"``)."""


class StackedMLP:
    """The policy and value MLPs of ``S`` agents as stacked tensors, with a written-out backward.

    Layer ``k`` of all ``2S`` nets is one ``(2S, in, out)`` tensor ``W[k]`` (rows ``0…S-1`` the
    agents' policy nets, ``S…2S-1`` their value nets) and one bias ``(2S, 1, out)``, so each layer
    is one ``baddbmm`` over ``2S >= 2`` matrices (torch rounds a product of a single matrix
    differently, so ``S = 1`` would not equal a row of ``S > 1``). The heads are stacked alike:
    row ``j`` of ``Wh`` the action head of agent ``j``, row ``S + j`` its value head (output in
    row 0; for ``n_u > 1`` the other rows are zero and, their gradient being zero, stay zero),
    stored ``(2S, n_u, H)`` (SB3's ``(out, in)``): with a single output a head is a
    matrix-vector product, for which this orientation keeps each head's weights contiguous.
    ``log_std`` is
    ``(S, 1, n_u)``.

    All parameters are views of one flat tensor :attr:`flat` (and their gradients views of
    :attr:`flat_grad`), so Adam makes one elementwise pass per step instead of one per tensor —
    the same arithmetic per element.
    """

    def __init__(
        self,
        S: int,
        n_x: int,
        hidden: Sequence[int],
        n_u: int,
        mlp: str = "torch",
        path: str | None = None,
    ) -> None:
        self.S, self.n_x, self.n_u = S, n_x, n_u
        self.hidden = tuple(hidden)
        self.mlp = mlp
        """``"c"``: forward and backward in :mod:`controllers._mlp_fast`; ``"torch"``."""
        self.path = (path or default_mlp_path()) if mlp == "c" else None
        """The C kernels' instruction-set path (``mlp="c"``), else ``None``."""
        sizes = [n_x, *hidden]
        L = len(hidden)
        shapes = [(2 * S, sizes[k], sizes[k + 1]) for k in range(L)]
        shapes += [(2 * S, 1, sizes[k + 1]) for k in range(L)]
        shapes += [(2 * S, n_u, sizes[-1]), (2 * S, n_u, 1), (S, 1, n_u)]
        self._spans, offset = [], 0
        for shape in shapes:
            self._spans.append((offset, shape))
            offset += math.prod(shape)
        self.flat = th.zeros(offset)
        """Every parameter of every agent, flat."""
        self.flat_grad = th.zeros(offset)
        """Their gradients, laid out as :attr:`flat`."""
        views, grads = self.split(self.flat), self.split(self.flat_grad)
        self.W, self.b = views[:L], views[L : 2 * L]
        self.Wh, self.bh, self.log_std = views[2 * L :]
        self.gW, self.gb = grads[:L], grads[L : 2 * L]
        self.gWh, self.gbh, self.glog_std = grads[2 * L :]
        self._buffers: dict[int, _Buffers] = {}
        self._last: _Buffers | None = None

    def split(self, flat: th.Tensor) -> list[th.Tensor]:
        """Views of a flat tensor laid out as :attr:`flat` (parameters, gradients, Adam state):
        ``[W_0…, b_0…, Wh, bh, log_std]``, each ``(k·S, …)`` with the agent inside axis 0."""
        return [flat[o : o + math.prod(shape)].view(shape) for o, shape in self._spans]

    def params(self) -> list[th.Tensor]:
        """The parameter views, in :meth:`split` order."""
        return self.split(self.flat)

    def grads(self) -> list[th.Tensor]:
        """The gradient views, in :meth:`split` order."""
        return self.split(self.flat_grad)

    def _new_buffers(self, B: int) -> _Buffers:
        S2 = 2 * self.S
        h = [th.empty(S2, B, W.shape[2]) for W in self.W]
        buf = _Buffers(
            th.empty(S2, B, self.n_x),
            h,
            [th.empty_like(x) for x in h],
            th.empty(S2, self.n_u, B),
            th.zeros(S2, self.n_u, B),
        )
        if self.mlp == "c":
            # the plan holds raw addresses: these buffers live as long as it (in buf), and the
            # parameters and gradients as long as this stack (views of flat and flat_grad)
            order = [buf.x, *self.W, *self.b, self.Wh, self.bh, *buf.h, buf.out, buf.g_out]
            order += [*self.gW, *self.gb, self.gWh, self.gbh, *buf.g]
            assert all(t.is_contiguous() and t.dtype == th.float32 for t in order)
            buf.plan = _mlp_fast.make(
                (self.n_x, *self.hidden),
                self.n_u,
                S2,
                B,
                tuple(t.data_ptr() for t in order),
                self.path,
            )
        return buf

    def forward(self, obs: th.Tensor, cache: bool = True) -> tuple[th.Tensor, th.Tensor]:
        """Action means ``(S, B, n_u)`` and values ``(S, B)`` for observations ``(S, B, n_x)``.

        ``h_k = tanh(b_k + h_{k-1} W_k)`` for both nets of every agent, then the linear heads
        (SB3 ``MlpExtractor``, ``action_net``, ``value_net``). ``tanh`` is numpy's, in place.
        The results are views of buffers that the next call with the same ``B`` overwrites;
        ``cache=False`` uses fresh buffers (for one-off batch sizes).
        """
        S, B = self.S, obs.shape[1]
        buf = self._buffers.get(B) if cache else None
        if buf is None:
            buf = self._new_buffers(B)
            if cache:
                self._buffers[B] = buf
        buf.x[:S] = obs
        buf.x[S:] = obs
        self._last = buf
        if buf.plan is not None:
            _mlp_fast.forward(buf.plan)
            return buf.out[:S].transpose(1, 2), buf.out[S:, 0]
        h = buf.x
        for W, b, out in zip(self.W, self.b, buf.h, strict=True):
            th.baddbmm(b, h, W, out=out)
            np.tanh(out.numpy(), out=out.numpy())
            h = out
        th.baddbmm(self.bh, self.Wh, h.transpose(1, 2), out=buf.out)
        return buf.out[:S].transpose(1, 2), buf.out[S:, 0]

    def backward(self, g_mean: th.Tensor, g_values: th.Tensor, g_log_std: th.Tensor) -> None:
        """Write every parameter's ``.grad`` from the loss gradients at the last ``forward``.

        Args:
            g_mean: ``∂L/∂μ`` ``(S, B, n_u)``.
            g_values: ``∂L/∂V`` ``(S, B)``.
            g_log_std: ``∂L/∂ log σ`` ``(S, 1, n_u)``.
        """
        buf, S = self._last, self.S
        assert buf is not None, "backward needs a forward first"
        gT = buf.g_out  # (2S, n_u, B)
        gT[:S] = g_mean.transpose(1, 2)
        gT[S:, 0] = g_values  # the value head's other rows stay 0
        self.glog_std.copy_(g_log_std)
        if buf.plan is not None:
            _mlp_fast.backward(buf.plan)
            return
        ins = [buf.x, *buf.h]
        th.bmm(gT, ins[-1], out=self.gWh)
        th.sum(gT, dim=2, keepdim=True, out=self.gbh)
        g = gT.transpose(1, 2)  # ∂L/∂out (2S, B, n_u)
        W_next = self.Wh.transpose(1, 2)  # (2S, H, n_u) as the (in, out) layers
        for k in reversed(range(len(self.W))):
            g_k = buf.g[k]
            if k == len(self.W) - 1 and self.n_u == 1:  # an outer product: elementwise
                th.mul(g, self.Wh, out=g_k)
            else:
                th.bmm(g, W_next.transpose(1, 2), out=g_k)  # ∂L/∂h_k
            th.ops.aten.tanh_backward.grad_input(g_k, buf.h[k], grad_input=g_k)  # · (1 - h_k²)
            th.bmm(ins[k].transpose(1, 2), g_k, out=self.gW[k])
            th.sum(g_k, dim=1, keepdim=True, out=self.gb[k])
            g, W_next = g_k, self.W[k]


def default_mlp_path() -> str | None:
    """The C kernels' instruction-set path in this process: :data:`MLP_PATH_ENV` if set, else
    the fastest this CPU runs (``_mlp_fast.paths()[0]``); ``None`` without the extension.

    Raises:
        ConfigError: :data:`MLP_PATH_ENV` names a path this CPU does not run.
    """
    if _mlp_fast is None:
        return None
    paths = _mlp_fast.paths()
    forced = os.environ.get(MLP_PATH_ENV, "").strip()
    if not forced:
        return paths[0]
    if forced not in paths:
        raise ConfigError(
            f"{MLP_PATH_ENV}={forced!r} is not a path of the C kernels this CPU runs; "
            f"it runs: {', '.join(paths)}"
        )
    return forced


def resolve_mlp(mlp: str, net_arch: Sequence[int]) -> str:
    """The backend ``mlp`` (one of :data:`MLP_BACKENDS`) means for hidden sizes ``net_arch``.

    ``"auto"`` is ``"c"`` only where the extension is built, the hidden sizes are multiples of
    16 and the kernels' path (:func:`default_mlp_path`) is one of :data:`C_FASTER_THAN_TORCH`; else
    ``"torch"`` (and, without the extension, one line on stderr says so).

    Raises:
        ConfigError: an unknown name, or ``"c"`` where it cannot run (the extension is not
            built, or a hidden size is not a multiple of 16).
    """
    if mlp not in MLP_BACKENDS:
        raise ConfigError(f"mlp must be one of {', '.join(MLP_BACKENDS)}, got {mlp!r}")
    fits = all(h % 16 == 0 for h in net_arch)
    if mlp == "c" and (_mlp_fast is None or not fits):
        why = (
            "the extension controllers._mlp_fast is not built (pip install -e .)"
            if _mlp_fast is None
            else f"net_arch {tuple(net_arch)} has a hidden size that is not a multiple of 16"
        )
        raise ConfigError(f"mlp='c' cannot run: {why}")
    if mlp == "auto":
        if _mlp_fast is None:
            native.note_fallback("controllers._mlp_fast")
            return "torch"
        return "c" if fits and default_mlp_path() in C_FASTER_THAN_TORCH else "torch"
    return mlp


def resolve_mlp_path(mlp: str, mlp_path: str | None) -> str | None:
    """The C kernels' instruction-set path a network on backend ``mlp`` (``"c"`` or ``"torch"``,
    as :func:`resolve_mlp` gives it) runs: ``mlp_path``, else :func:`default_mlp_path`, with
    ``"c"``; ``None`` with ``"torch"``.

    Raises:
        ConfigError: ``mlp_path`` is not one of the paths this CPU runs.
    """
    if mlp_path is not None and _mlp_fast is not None and mlp_path not in _mlp_fast.paths():
        runs = ", ".join(_mlp_fast.paths())
        raise ConfigError(
            f"mlp_path must be one of the paths this CPU runs ({runs}), got {mlp_path!r}"
        )
    return (mlp_path or default_mlp_path()) if mlp == "c" else None
