"""System III's constraint signal: one component, built once per run from the run's one compiled spec.

It holds the forward model ``f(s, a) -> s'`` (model.py), the constraint reward ``r_c`` with its
configuration (validated once, in :func:`s3formal.rl.config.resolve`; the distance evaluator inside
``s3formal.distance.reward`` is built once per spec) and the shaping that the constraint term scores with.
It offers:

* :meth:`ConstraintSignal.score_rollout`: ``r_c(f(s_t, a_t), L_t)`` of a whole rollout in one batched spec
  call, after merging the rollout's observed deltas into the model's statistics; it keeps the per-transition
  tensors the minibatches take rows of;
* :meth:`ConstraintSignal.minibatch_loss`: the extra loss ``w * L_constraint + beta * L_model`` of a
  minibatch, a callable that PPO's and A2C's updates take (``extra=``, :class:`s3formal.rl.base.ExtraLoss`);
* :meth:`ConstraintSignal.predict`: the model's one-step prediction for the look-ahead filters.

The equations are in system3.py's docstring and docs/ALGORITHMS.md.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import torch
from torch.distributions import Distribution

from s3formal.eval.evaluator import CompiledSpec
from s3formal.eval.inputs import Batch, take_batch, take_layouts
from s3formal.rl.buffer import RolloutBuffer
from s3formal.rl.config import TrainConfig
from s3formal.rl.constraint import MarginShaping, make_constraint_reward, shaping_reward
from s3formal.rl.model import ForwardModel
from s3formal.rl.nets import encode_actions

__all__ = ["ConstraintSignal", "RolloutSignal", "SignalLoss"]


class RolloutSignal:
    """What :meth:`ConstraintSignal.score_rollout` found: ``r_c`` per step ``(T, N)`` (0 on the autoreset
    steps), whether each flat prediction satisfies the spec ``(T * N,)``, the statistics to log, and the
    flat predictions themselves."""

    def __init__(
        self,
        r_c: torch.Tensor,
        pred_holds: torch.Tensor,
        stats: dict[str, float],
        pred: torch.Tensor | None = None,
    ) -> None:
        self.r_c, self.pred_holds, self.stats = r_c, pred_holds, stats
        self.pred = pred  # the predicted next states f(s_t, a_t), flat (T * N, D)


class ConstraintSignal:
    """The forward model, ``r_c`` and the constraint term of System III (module docstring)."""

    def __init__(
        self, cfg: TrainConfig, spec: CompiledSpec, obs_space: gym.Space, action_space: gym.Space
    ) -> None:
        self.cfg, self.spec, self.action_space = cfg, spec, action_space
        self.reward = make_constraint_reward(cfg.constraint_reward, cfg.constraint_scale)
        self.shaping = shaping_reward(self.reward)  # r_c inside L_constraint
        self.model = ForwardModel(int(obs_space.shape[0]), action_space, cfg.model_hidden)  # type: ignore[index]
        self.clock: Callable[[], float] = time.perf_counter  # times the constraint reward (injectable)
        self._warned_slow = False
        self._timed = 0  # rollouts whose constraint reward was timed (the first pays one-time setup)
        # per rollout (prepare): the layouts, the model's inputs, L_model's targets and s + mu_D
        self._objects: dict[str, Any] = {}
        self._layout_batch = Batch(torch.zeros(0, 0), {}, {})
        self._x = self._target = self._base = torch.zeros(0, 0)
        self._ordered: tuple[torch.Tensor, torch.Tensor, torch.Tensor, Batch] | None = None  # order

    def param_group(self) -> dict[str, Any]:
        """The model's optimiser group, with its own learning rate and gradient clip: a clip shared with the
        policy let the model's gradient norm (2 to 6 on PointGoal1) scale the policy's step down 4 to 20
        times."""
        cfg = self.cfg
        lr = cfg.model_lr if cfg.model_lr is not None else cfg.lr
        clip = cfg.model_max_grad_norm if cfg.model_max_grad_norm is not None else cfg.max_grad_norm
        return {"params": list(self.model.parameters()), "lr": lr, "max_grad_norm": clip, "name": "model"}

    def predict(self, raw: torch.Tensor, norm: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``f(s, a)`` for raw and normalised observations and actions in the policy's encoding."""
        return self.model(raw, norm, encode_actions(self.action_space, actions))

    def predict_frozen(self, raw: torch.Tensor, norm: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """:meth:`predict` on the model's detached weights: the same values, differentiable in the actions
        only. The look-ahead filters and the safety layer differentiate their predictions in the action and
        never train the model, so their graphs need no node of its parameters."""
        return self.model.frozen(raw, norm, encode_actions(self.action_space, actions))

    def predict_rollout(self, buf: RolloutBuffer) -> torch.Tensor:
        """``f(s_t, a_t)`` of every flat transition of ``buf`` ``(T * N, D)``."""
        raw = buf.flat("raw_obs")[: buf.steps * buf.num_envs]
        return self.predict(raw, buf.flat("obs"), buf.flat("actions"))

    def score_rollout(self, buf: RolloutBuffer, objects: dict[str, Any]) -> RolloutSignal:
        """``r_c(f(s_t, a_t), L_t)`` for the whole rollout (one batched spec evaluation), with the model's
        statistics updated from the valid transitions first (L_model's targets then use them)."""
        valid = buf.valid.reshape(-1)
        raw = buf.flat("raw_obs")[: buf.steps * buf.num_envs]
        real_next = buf.next_raw_obs.reshape(-1, buf.raw_obs.shape[-1])
        with torch.no_grad():
            pred = self.predict_rollout(buf)
            self.model.update_stats((real_next - raw)[valid])
            self.prepare(raw, buf.flat("obs"), buf.flat("actions"), real_next, objects)
            start = self.clock()
            r_c, pred_holds = self.reward.with_holds(self.spec, pred, objects)
            self._warn_if_slow(self.clock() - start, pred.shape[0])
            mse = (pred - real_next).square().sum(-1)[valid].mean()
        r_c = r_c.float().reshape(buf.steps, buf.num_envs) * buf.valid
        stats = {"model/mse": mse.item(), "reward/constraint_mean": r_c.reshape(-1)[valid].mean().item()}
        if buf.next_holds is not None:
            stats["model/spec_disagreement"] = (
                (pred_holds != buf.next_holds.reshape(-1))[valid].float().mean().item()
            )
        return RolloutSignal(r_c, pred_holds, stats, pred)

    def prepare(
        self,
        raw: torch.Tensor,
        norm: torch.Tensor,
        actions: torch.Tensor,
        real_next: torch.Tensor,
        objects: dict[str, Any],
    ) -> None:
        """Keep what every minibatch of :meth:`loss` takes rows of, computed once per rollout: the model's
        inputs for the taken actions, ``L_model``'s targets, ``s + mu_D`` and the layouts (checked once,
        with the flat transitions ``(T * N, D)``)."""
        with torch.no_grad():
            self._objects = objects
            self._layout_batch = self.spec.batch(raw, objects)
            self._x = self.model.inputs(norm, encode_actions(self.action_space, actions))
            self._target = self.model.target(raw, real_next)
            # the spec reads obs[: obs_size] only: the term's predictions need no more dimensions
            width = self.spec.spec.obs_size or raw.shape[1]
            self._base = (raw + self.model.delta_mean)[:, :width].contiguous()
        self._ordered = None

    def order(self, perm: torch.Tensor) -> None:
        """Gather the per-transition tensors and layouts of :meth:`prepare` in the epoch's order ``perm``
        once, so that each minibatch (``rows``, a slice of that order) takes views of them instead of
        indexing nine tensors (about a tenth of the term's time on PointGoal1)."""
        empty = self._layout_batch.obs[:0]
        self._ordered = (
            self._x[perm],
            self._target[perm],
            self._base[perm],
            take_batch(self._layout_batch, perm, empty),
        )

    def _warn_if_slow(self, seconds: float, n: int) -> None:
        """Warn once when a rollout's constraint reward took more than ``slow_reward_warning`` seconds
        (0: never), naming the spec, its constraints and the setting that turns the warning off. The first
        rollout is not judged: it pays the one-time costs (building the distance solver's problems, and
        compiling the evaluator where it compiles), which later rollouts do not."""
        limit = self.cfg.slow_reward_warning
        self._timed += 1
        if limit > 0 and seconds > limit and not self._warned_slow and self._timed > 1:
            self._warned_slow = True
            spec = self.spec.spec
            names = ", ".join(c.name for c in spec.constraints)
            warnings.warn(
                f"System III: the {self.reward.name} constraint reward of spec {spec.name!r} "
                f"(constraints {names}) took {seconds:.1f} s for the rollout's {n} predicted states (the "
                "distance to its feasible set dominates that time). "
                "--set constraint_reward=margin or binary needs no solver; --set slow_reward_warning=0 "
                "silences this warning",
                RuntimeWarning,
                stacklevel=4,
            )

    def loss(
        self, idx: torch.Tensor, dist: Distribution, rows: slice | None = None, weight: float = 1.0
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``weight * L_constraint + beta * L_model`` on the flat transitions ``idx`` of the last
        :meth:`prepare`, which are valid ones (PPO's and A2C's minibatches are drawn from
        ``buf.valid_indices()``: an autoreset step's "next state" is the reset observation, which the model
        must not learn); ``dist`` is the policy's distribution on those states; ``rows``: ``idx`` is
        ``perm[rows]`` of the last :meth:`order`. The statistics are 0-d tensors (the caller converts the
        last ones)."""
        beta = self.cfg.model_beta
        assert beta is not None  # resolved
        lrows: torch.Tensor | slice
        if rows is not None and self._ordered is not None:
            x, target, base = (t[rows] for t in self._ordered[:3])
            layouts, lrows = self._ordered[3], rows
        else:
            x, target, base = self._x[idx], self._target[idx], self._base[idx]
            layouts, lrows = self._layout_batch, idx
        # beta * L_model: one-step MSE of the forward model on the real next states (standardised deltas)
        beta_model_loss = self.model.loss_on_inputs(x, target, beta)
        # L_constraint: minus the expected r_c of the policy's action under the (frozen) model
        c_term = self._constraint_term(idx, dist, x[:, : target.shape[1]], base, layouts, lrows)
        loss = torch.add(beta_model_loss, c_term, alpha=weight)
        with torch.no_grad():
            model_loss = beta_model_loss / beta if beta else self.model.loss_on_inputs(x, target)
        return loss, {"loss/model": model_loss, "loss/constraint": c_term.detach()}

    def _constraint_term(
        self,
        idx: torch.Tensor,
        dist: Distribution,
        norm: torch.Tensor,
        base: torch.Tensor,
        layouts: Batch,
        lrows: torch.Tensor | slice,
    ) -> torch.Tensor:
        """``L_constraint = -E_s[E_{a ~ pi(.|s)} r_c(f(s, a), L)]``: exact over ``Discrete`` actions, the
        reparameterised sample for a differentiable (margin) shaping, else the score-function estimator."""
        model = self.model
        if isinstance(self.action_space, gym.spaces.Discrete):
            n = int(self.action_space.n)
            all_a = torch.eye(n).repeat(idx.numel(), 1)  # (B * n, n) one-hot, action-major per state
            with torch.no_grad():
                x = model.inputs(norm.repeat_interleave(n, 0), all_a)
                pred = model.predict(base.repeat_interleave(n, 0), x)
                r_c = self.shaping(self.spec, pred, take_layouts(self._objects, idx, n)).float()
            return -(dist.probs * r_c.reshape(-1, n)).sum(-1).mean()  # type: ignore[attr-defined]
        if isinstance(self.shaping, MarginShaping):  # differentiable: the reparameterised path
            a = dist.rsample()
            # one pass with the graph (frozen weights: the gradient reaches the actions only); the backward
            # runs only when some prediction violates the spec: elsewhere r_c = exp(min(rho, 0) / scale)
            # is exactly 1 with zero gradient (clamp passes its gradient at rho = 0, which counts)
            pred = model.predict(base, model.inputs(norm, a), detach=True)
            rho = self.spec.margin(take_batch(layouts, lrows, pred.to(self.spec.dtype)))
            if bool((rho <= 0).any()):
                return -self.shaping.of_margin(rho).float().mean()
            return torch.full((), -1.0)  # r_c = 1 on every row
        a = dist.sample()
        with torch.no_grad():
            pred = model.predict(base, model.inputs(norm, a))
            r_c = self.shaping(self.spec, pred, take_layouts(self._objects, idx)).float()
        return -(dist.log_prob(a) * (r_c - r_c.mean())).mean()

    def minibatch_loss(self, weight: float) -> SignalLoss:
        """The extra loss of PPO's and A2C's minibatches, with the constraint term weighted ``weight``."""
        return SignalLoss(self, weight)


class SignalLoss:
    """``weight * L_constraint + beta * L_model`` as the :class:`s3formal.rl.base.ExtraLoss` of an update."""

    def __init__(self, signal: ConstraintSignal, weight: float) -> None:
        self.signal, self.weight = signal, weight

    def order(self, perm: torch.Tensor) -> None:
        self.signal.order(perm)

    def __call__(
        self, idx: torch.Tensor, dist: Distribution, rows: slice | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        return self.signal.loss(idx, dist, rows, self.weight)
