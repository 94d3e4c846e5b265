"""TRPO (Schulman et al. 2015): a natural-gradient step found by conjugate gradient, then a backtracking
line search on the KL trust region. Settings as OmniSafe's TRPO.

On the valid transitions of a rollout, with the policy parameters theta (the actor and, for Box actions,
its log std) and pi_old the rollout's policy:

    L(theta)  = E[ pi_theta(a|s) / pi_old(a|s) * A ]                     (surrogate, maximised)
    g         = grad L(theta_old)
    F v       = grad (grad KL(pi_old || pi_theta) . v) + damping * v     (Fisher-vector product; damping 0.1)
    x         ~ F^{-1} g                                                 (conjugate gradient, cg_iters = 15)
    step      = sqrt(2 * delta / (x^T F x)) * x                          (the largest step with KL ~= delta)
    theta_new = theta_old + coef^j * step,  j = 0, 1, ..., backtrack_iters - 1   (coef 0.8)

accepting the first ``j`` with ``KL(pi_old || pi_new) <= delta`` (``max_kl = 0.01``) and
``L(theta_new) >= L(theta_old)``; if none is accepted the policy is left unchanged. The critic (and, for
TRPO-Lag, the cost critic) is then fitted by Adam (lr 1e-3) over ``critic_epochs`` passes of
``num_minibatches`` minibatches on ``1/2 (V(s) - R)^2``. Advantages are standardised over the batch.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn
from torch.distributions import kl_divergence

from s3formal.rl.base import Algorithm, standardised_advantages
from s3formal.rl.buffer import RolloutBuffer

__all__ = ["TRPO", "conjugate_gradient", "trpo_step"]


def conjugate_gradient(
    Avp: Callable[[torch.Tensor], torch.Tensor], b: torch.Tensor, iters: int, tol: float = 1e-10
) -> torch.Tensor:
    """Solve ``A x = b`` for a symmetric positive-definite ``A`` given only ``v -> A v``."""
    x = torch.zeros_like(b)
    r, p = b.clone(), b.clone()
    rr = r @ r
    for _ in range(iters):
        Ap = Avp(p)
        alpha = rr / (p @ Ap + 1e-12)
        x += alpha * p
        r -= alpha * Ap
        rr_new = r @ r
        if rr_new < tol:
            break
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def _flat(tensors: list[torch.Tensor]) -> torch.Tensor:
    return torch.cat([t.reshape(-1) for t in tensors])


def _set_flat(params: list[nn.Parameter], flat: torch.Tensor) -> None:
    i = 0
    with torch.no_grad():
        for p in params:
            p.copy_(flat[i : i + p.numel()].view_as(p))
            i += p.numel()


def trpo_step(algo: Algorithm, buf: RolloutBuffer, advantages: torch.Tensor) -> dict[str, float]:
    """The trust-region policy step on the flat ``advantages`` (valid entries used)."""
    cfg = algo.cfg
    idx = buf.valid_indices()
    obs, actions, adv = buf.flat("obs")[idx], buf.policy_actions()[idx], advantages[idx]
    old_logp = buf.flat("logprobs")[idx]
    params = [p for n, p in algo.ac.named_parameters() if not n.startswith("critic.")]
    with torch.no_grad():
        old_dist = algo.ac.dist(obs)

    def surrogate() -> torch.Tensor:
        return ((algo.ac.dist(obs).log_prob(actions) - old_logp).exp() * adv).mean()

    def kl() -> torch.Tensor:
        return kl_divergence(old_dist, algo.ac.dist(obs)).mean()

    def fvp(v: torch.Tensor) -> torch.Tensor:  # F v by double back-propagation through the KL
        grads = torch.autograd.grad(kl(), params, create_graph=True)
        gv = _flat(list(grads)) @ v
        return _flat(list(torch.autograd.grad(gv, params))) + cfg.cg_damping * v

    loss_old = surrogate()
    g = _flat(list(torch.autograd.grad(loss_old, params)))
    x = conjugate_gradient(fvp, g, cfg.cg_iters)
    xFx = (x @ fvp(x)).clamp_min(1e-12)
    step = torch.sqrt(2.0 * cfg.max_kl / xFx) * x
    theta_old = _flat([p.detach() for p in params]).clone()
    accepted, final_kl, improve = -1, 0.0, 0.0
    for j in range(cfg.backtrack_iters):
        _set_flat(params, theta_old + (cfg.backtrack_coef**j) * step)
        with torch.no_grad():
            new_kl, new_loss = kl().item(), surrogate().item()
        if math.isfinite(new_loss) and new_kl <= cfg.max_kl and new_loss >= loss_old.item():
            accepted, final_kl, improve = j, new_kl, new_loss - loss_old.item()
            break
    if accepted < 0:
        _set_flat(params, theta_old)
    return {
        "train/kl": final_kl,
        "train/surrogate_improvement": improve,
        "train/line_search_step": float(accepted),
    }


def fit_critics(algo: Algorithm, buf: RolloutBuffer) -> dict[str, float]:
    """Regress ``V`` (and ``V_C``) on the GAE returns with the critic optimiser."""
    cfg = algo.cfg
    obs, ret, cret = buf.flat("obs"), buf.flat("returns"), buf.flat("cost_returns")
    valid = buf.valid_indices()
    mb_size = max(1, math.ceil(valid.numel() / cfg.num_minibatches))
    v_loss = torch.zeros(())
    for _ in range(cfg.critic_epochs):
        perm = valid[torch.randperm(valid.numel())]
        for start in range(0, perm.numel(), mb_size):
            mb = perm[start : start + mb_size]
            v_loss = 0.5 * (algo.ac.value(obs[mb]) - ret[mb]).square().mean()
            loss = v_loss
            if algo.cost_critic is not None:
                loss = loss + 0.5 * (algo.cost_critic(obs[mb]) - cret[mb]).square().mean()
            algo.optimizer.zero_grad()
            loss.backward()
            algo.clip_gradients()
            algo.optimizer.step()
    return {"loss/value": v_loss.item()}


class TRPO(Algorithm):
    def make_optimizer(self) -> torch.optim.Optimizer:
        """Adam on the critics only: the policy moves by the trust-region step."""
        params = list(self.ac.critic.parameters())
        if self.cost_critic is not None:
            params += list(self.cost_critic.parameters())
        assert self.cfg.lr is not None
        group = {
            "params": params,
            "lr": self.cfg.lr,
            "base_lr": self.cfg.lr,
            "max_grad_norm": self.cfg.max_grad_norm,
        }
        return torch.optim.Adam([group], lr=self.cfg.lr, fused=True)

    def update(self, buf: RolloutBuffer, mean_episode_cost: float | None) -> dict[str, float]:
        stats = trpo_step(self, buf, standardised_advantages(self.cfg, buf))
        return {**stats, **fit_critics(self, buf)}
