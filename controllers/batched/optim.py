"""The PPO update's arithmetic for ``S`` agents at once: the gradient of SB3's PPO loss w.r.t.
the networks' outputs (:func:`ppo_loss_grads`), the per-agent gradient-norm clip
(:func:`clip_grad_norms`) and torch's Adam step on one flat tensor (:class:`FlatAdam`).

Nothing couples the agents: the loss is ``Σ_j L_j(θ_j)``, whose gradient w.r.t. ``θ_j`` is
``∇L_j``; the clip is per agent and Adam is elementwise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch as th

from controllers.ppo_config import PPOConfig

__all__ = ["LOG_SQRT_2PI", "FlatAdam", "clip_grad_norms", "ppo_loss_grads"]

LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))
"""``log √(2π)``, as ``torch.distributions.Normal.log_prob`` computes it."""


def ppo_loss_grads(
    mean: th.Tensor,
    values: th.Tensor,
    log_std: th.Tensor,
    actions: th.Tensor,
    old_log_prob: th.Tensor,
    advantages: th.Tensor,
    returns: th.Tensor,
    cfg: PPOConfig,
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """Gradients of SB3's PPO loss of one minibatch w.r.t. ``μ``, ``V`` and ``log σ``, per agent.

    The loss is SB3's ``PPO.train`` (PPO paper eqs. 7 and 9, SB3's signs), with torch's
    ``Normal`` in the same order of operations for the forward quantities that decide branches
    (log likelihood, ratio, clipping):
    ``L = -mean(min(ρÂ, clip(ρ, 1 - ε, 1 + ε)Â)) - c_ent mean(H) + c_vf mean((R̂ - V)²)``,
    ``ρ = exp(log π - log π_old)``, ``Â`` normalized per minibatch (unless ``B = 1``). Its
    gradient, as torch's autograd forms it (``min`` gives the smaller branch the gradient and
    splits it in half on a tie, ``w₁``/``w₂`` ∈ {0, ½, 1}; ``clamp`` passes it on
    ``[1 - ε, 1 + ε]``): ``∂L/∂ρ = -Â (w₁ + w₂ 1[ρ ∈ [1-ε, 1+ε]]) / B``, ``∂L/∂log π = ρ ∂L/∂ρ``,
    ``∂L/∂μ = ∂L/∂log π (a - μ)/σ²``, ``∂L/∂log σ = Σ_B ∂L/∂log π ((a - μ)²/σ² - 1) - c_ent``,
    ``∂L/∂V = -2 c_vf (R̂ - V)/B``. (Tested against autograd of SB3's loss.)

    Args:
        mean: action means ``(S, B, n_u)``.
        values: ``V(o)`` ``(S, B)``.
        log_std: ``(S, 1, n_u)``.
        actions: ``(S, B, n_u)``.
        old_log_prob: ``log π_old(a|o)`` ``(S, B)``.
        advantages: ``Â`` ``(S, B)`` (before normalization).
        returns: ``R̂`` ``(S, B)``.
        cfg: clip range and loss weights.

    Returns:
        ``(∂L/∂μ, ∂L/∂V, ∂L/∂log σ)`` of the shapes of ``mean``, ``values``, ``log_std``.
    """
    B, clip = mean.shape[1], cfg.clip_range
    std = log_std.exp()  # SB3: ones_like(mean) * log_std.exp() (the same numbers)
    var = std**2
    d = actions - mean
    log_prob = (-(d**2) / (2 * var) - std.log() - LOG_SQRT_2PI).sum(-1)
    adv = advantages
    if B > 1:  # SB3: normalization makes no sense for a minibatch of one
        adv = (adv - adv.mean(1, keepdim=True)) / (adv.std(1, keepdim=True) + 1e-8)
    ratio = th.exp(log_prob - old_log_prob)
    # Which branch of min(ρÂ, clip(ρ)Â) passes the gradient (w₁ + w₂ 1[inside] above): inside
    # [1-ε, 1+ε] clamp returns ρ itself, the two terms tie and the halves add up to 1; outside,
    # only the unclipped term can pass it, when it is the smaller one.
    inside = (ratio >= 1 - clip) & (ratio <= 1 + clip)
    active = inside | (adv * ratio < adv * th.clamp(ratio, 1 - clip, 1 + clip))
    g_log_prob = ((-1.0 / B) * adv * active * ratio)[..., None]
    z = d / var
    g_mean = g_log_prob * z
    g_log_std = (g_log_prob * (d * z - 1)).sum(1, keepdim=True) - cfg.ent_coef
    g_values = (-2.0 * cfg.vf_coef / B) * (returns - values)
    return g_mean, g_values, g_log_std


class FlatAdam:
    """torch's ``Adam`` step on one tensor — the single-tensor CPU path SB3's optimizer takes.

    ``m ← β₁m + (1-β₁)g`` (``lerp``), ``v ← β₂v + (1-β₂)g²``,
    ``θ ← θ - (lr / (1-β₁ᵗ)) m / (√v / √(1-β₂ᵗ) + eps)`` — torch's operations in torch's order
    (``torch.optim.adam._single_tensor_adam``, tested bit for bit), without the optimizer's
    per-call bookkeeping. Elementwise, so one flat tensor of ``S`` agents is ``S`` optimizers.
    """

    def __init__(self, param: th.Tensor, grad: th.Tensor, lr: float, eps: float = 1e-5) -> None:
        self.param, self.grad, self.lr, self.eps = param, grad, lr, eps
        self.beta1, self.beta2 = 0.9, 0.999  # torch's (and SB3's) defaults
        self.steps = 0
        self.exp_avg = th.zeros_like(param)
        self.exp_avg_sq = th.zeros_like(param)
        self._denom = th.empty_like(param)

    def step(self) -> None:
        """One step from the current ``grad``."""
        b1, b2, g = self.beta1, self.beta2, self.grad
        self.steps += 1
        self.exp_avg.lerp_(g, 1 - b1)
        self.exp_avg_sq.mul_(b2).addcmul_(g, g, value=1 - b2)
        step = float(self.steps)
        step_size = self.lr / (1 - b1**step)
        bias_correction2_sqrt = (1 - b2**step) ** 0.5
        th.sqrt(self.exp_avg_sq, out=self._denom)
        self._denom.div_(bias_correction2_sqrt).add_(self.eps)
        self.param.addcdiv_(self.exp_avg, self._denom, value=-step_size)


def clip_grad_norms(grads: Sequence[th.Tensor], S: int, max_norm: float) -> None:
    """``torch.nn.utils.clip_grad_norm_`` per agent (its norm over all its parameters), in place.

    Args:
        grads: the gradient views of a :class:`~controllers.batched.mlp.StackedMLP`
            (:meth:`~controllers.batched.mlp.StackedMLP.grads`), each with the agent inside axis 0.
        S: agents.
        max_norm: the largest gradient norm an agent keeps.
    """
    norms = [th.linalg.vector_norm(g.view(g.shape[0] // S, S, -1), dim=-1) for g in grads]
    # (S, n_params) rows, each reduced contiguously: the same order for any S
    total = th.linalg.vector_norm(th.cat(norms, dim=0).T.contiguous(), dim=1)
    coef = th.clamp(max_norm / (total + 1e-6), max=1.0)
    for g in grads:
        g.view(g.shape[0] // S, S, -1).mul_(coef[None, :, None])
