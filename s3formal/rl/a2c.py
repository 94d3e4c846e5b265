"""A2C with GAE: the synchronous form of A3C (Mnih et al. 2016), the base learner of the System III paper.

One gradient step per rollout of ``num_steps`` (default 5) steps in ``N`` envs, on all valid transitions:

    L = -E[ log pi_theta(a_t | s_t) * A_t ] + vf_coef * 1/2 E[(V(s_t) - R_t)^2] - ent_coef * H[pi(.|s_t)]
        (+ the algorithm's extra term: System III's lambda * L_c + beta * L_model)

with ``A_t`` GAE(gamma, lambda) (standardised over the batch when ``norm_adv``), ``R_t = A_t + V(s_t)``,
Adam (lr 7e-4, eps 1e-5) and gradient-norm clipping at ``max_grad_norm`` (per parameter group, as in
PPO). The asynchronous workers of A3C are replaced by the vector env's synchronous ones (the usual A2C
reading).
"""

from __future__ import annotations

from s3formal.rl.base import Algorithm, standardise
from s3formal.rl.buffer import RolloutBuffer

__all__ = ["A2C"]


class A2C(Algorithm):
    def update(self, buf: RolloutBuffer, mean_episode_cost: float | None) -> dict[str, float]:
        cfg = self.cfg
        idx = buf.valid_indices()
        obs, actions = buf.flat("obs")[idx], buf.flat("actions")[idx]
        adv, ret = buf.flat("advantages")[idx], buf.flat("returns")[idx]
        if cfg.norm_adv:
            adv = standardise(adv)
        dist = self.ac.dist(obs)
        pg_loss = -(dist.log_prob(actions) * adv).mean()  # the policy-gradient estimator E[grad log pi * A]
        v_loss = 0.5 * (self.ac.value(obs) - ret).square().mean()
        entropy = dist.entropy().mean()
        extra, stats = self.extra_loss(buf, idx, dist)
        loss = pg_loss + cfg.vf_coef * v_loss - cfg.ent_coef * entropy + extra
        self.optimizer.zero_grad()
        loss.backward()
        self.clip_gradients()
        self.optimizer.step()
        return {
            **{k: float(v) for k, v in stats.items()},
            "loss/policy": pg_loss.item(),
            "loss/value": v_loss.item(),
            "loss/entropy": entropy.item(),
        }
