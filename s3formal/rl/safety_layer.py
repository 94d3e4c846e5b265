"""A minimal-intervention safety layer (``lookahead = "project"``; beyond the paper, after Dalal et al. 2018,
"Safe Exploration in Continuous Action Spaces").

The policy proposes ``a`` (its sample, or its mean when deterministic). The layer predicts, with System
III's forward model and the action held for ``H = lookahead_horizon`` steps, the states
``s_1 = f(s, a), s_{h+1} = f(s_h, a)`` and their spec margins ``rho_h(a) = rho(s_h, L)``. When every
``rho_h(a) > 0`` the proposal passes unchanged (collection stays on-policy). Otherwise it is corrected by
the smallest change that makes the linearised margins non-negative::

    a' = argmin_b ||b - a||^2   s.t.   rho_h(a) + g_h^T (b - a) >= eps  for h = 1..H,   low <= b <= high

with ``g_h = d rho_h / d a`` through the model and the spec's margin (autograd, batched over the envs).
With one active constraint this is Dalal et al.'s closed form ``a' = a + max(0, (eps - rho) / ||g||^2) g``.
With several (the steps of the horizon, and the spec's margin is the minimum of its constraints, whose
active piece the gradient follows) the layer takes that closed form on the most violated one, clips to the
action box, re-linearises at the new action and repeats (``iters`` rounds, default 5): cyclic projections
onto the linearised constraints, which reach a point satisfying all of them when the linearisation holds,
but not necessarily the closest one. A correction that still predicts a violation after the last round is
kept (it is the least violating found) and counted in ``lookahead/none_ok_rate``.

The executed action is stored with its log-probability under the policy, ``log pi_old(a' | s)``, as for the
look-ahead filter (lookahead.py): where the layer intervenes, PPO's ratio ``pi_theta(a'|s) / pi_old(a'|s)``
is not the importance weight of the corrected distribution, and the clipped update pulls the policy
towards the corrected actions; where it does not, the step is exactly on-policy.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch.distributions import Distribution

from s3formal.errors import ConfigError
from s3formal.eval.evaluator import CompiledSpec
from s3formal.eval.inputs import take_layouts
from s3formal.rl.lookahead import FilterStats, Predict, layout_rows

__all__ = ["SafetyLayer"]


def _rows_of(arrays: Mapping[str, Any], idx: torch.Tensor) -> dict[str, Any]:
    """The envs ``idx`` of per-env layouts or velocities (``(N, ...)`` arrays, or object arrays)."""
    rows = idx.numpy()
    return {k: np.asarray(v)[rows] for k, v in arrays.items()}


class SafetyLayer:
    """Corrects a policy's ``Box`` actions by the smallest change that keeps the predicted margins >= eps."""

    name = "project"

    def __init__(
        self,
        spec: CompiledSpec,
        predict: Predict,
        action_space: gym.Space,
        horizon: int = 1,
        normalise: Callable[[torch.Tensor], torch.Tensor] | None = None,
        iters: int = 5,
        eps: float = 1e-3,
        motion: str = "constant-velocity",
    ) -> None:
        if not isinstance(action_space, gym.spaces.Box):
            raise ConfigError(
                "lookahead: 'project' corrects continuous (Box) actions; for Discrete actions use 'model'"
            )
        self.spec, self.predict, self.horizon = spec, predict, max(int(horizon), 1)
        self.normalise = normalise if normalise is not None else (lambda x: x)
        self.low = torch.as_tensor(action_space.low, dtype=torch.float32).reshape(-1)
        self.high = torch.as_tensor(action_space.high, dtype=torch.float32).reshape(-1)
        self.iters, self.eps = int(iters), float(eps)
        self.stats = FilterStats()  # what select counts when given no other
        self.motion = motion  # moving objects: "constant-velocity" extrapolation or "static" (motion.py)

    def margins(
        self,
        raw: torch.Tensor,
        norm: torch.Tensor,
        actions: torch.Tensor,
        layout: Mapping[str, Any],
        velocity: Mapping[str, np.ndarray] | None = None,
    ) -> torch.Tensor:
        """``(N, H)``: the spec's margin on each predicted state, the action held (differentiable in it);
        the ``h``-th state against the layout moved on ``h`` steps at ``velocity`` (motion.py)."""
        n = raw.shape[0]
        states = []
        for h in range(self.horizon):
            raw = self.predict(raw, norm if h == 0 else self.normalise(raw), actions)
            states.append(raw)
        pred = torch.cat(states, 0).to(self.spec.dtype)  # (H * N, D), step-major
        moving = velocity if self.motion != "static" else None
        objects = take_layouts(*layout_rows(self.spec, layout, moving, torch.arange(n), self.horizon))
        return self.spec.margin(pred, objects).reshape(self.horizon, n).T

    def correct(
        self,
        raw: torch.Tensor,
        norm: torch.Tensor,
        actions: torch.Tensor,
        layout: Mapping[str, Any],
        velocity: Mapping[str, np.ndarray] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The corrected actions, which envs were corrected, and which still predict a violation."""
        a0 = actions.detach().float()
        a = torch.clamp(a0, self.low, self.high)
        with torch.no_grad():
            rho = self.margins(raw, norm, a, layout, velocity)
        unsafe = ~(rho > 0).all(1)
        out = a0.clone()
        if not bool(unsafe.any()):
            return out, unsafe, unsafe
        idx = torch.nonzero(unsafe).flatten()
        sub_raw, sub_norm, b = raw[idx], norm[idx], a[idx].clone()
        sub_layout = _rows_of(layout, idx)
        sub_vel = None if velocity is None else _rows_of(velocity, idx)
        for _ in range(self.iters):
            b.requires_grad_(True)
            m = self.margins(sub_raw, sub_norm, b, sub_layout, sub_vel)  # (K, H)
            worst, _ = m.min(1)
            (g,) = torch.autograd.grad(worst.sum(), b)
            with torch.no_grad():
                need = (self.eps - worst).clamp(min=0).to(b.dtype)  # only the violated ones move
                g = g.to(b.dtype)
                step = need / g.square().sum(-1).clamp(min=1e-12)
                b = torch.clamp(b.detach() + step.unsqueeze(-1) * g, self.low, self.high)
                if bool((need == 0).all()):
                    break
        with torch.no_grad():
            still = torch.zeros_like(unsafe)
            still[idx] = ~(self.margins(sub_raw, sub_norm, b, sub_layout, sub_vel) > 0).all(1)
        out[idx] = b.detach()
        return out, unsafe, still

    def select(
        self,
        dist: Distribution,
        raw: torch.Tensor,
        norm: torch.Tensor,
        layout: Mapping[str, Any],
        deterministic: bool = False,
        stats: FilterStats | None = None,
        *,
        velocity: Mapping[str, np.ndarray] | None = None,
    ) -> torch.Tensor:
        """The policy's proposal, corrected where its predictions violate the spec; counted in ``stats``
        (default: the layer's own)."""
        proposal = dist.mean if deterministic else dist.sample()
        with torch.enable_grad():
            chosen, corrected, still = self.correct(raw, norm, proposal, layout, velocity)
        stats = self.stats if stats is None else stats
        stats.steps += raw.shape[0]
        stats.overridden += int(corrected.sum())
        stats.none_ok += int(still.sum())
        return chosen
