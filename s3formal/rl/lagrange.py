"""Lagrange multipliers for constrained RL: OmniSafe's gradient-ascent one and a PID variant.

The constrained problem ``max_pi J_R(pi)  s.t.  J_C(pi) <= d`` is solved on its Lagrangian
``L(pi, lambda) = J_R(pi) - lambda * (J_C(pi) - d)``, with ``lambda >= 0``:

* :class:`Lagrange` (OmniSafe's ``Lagrange``, used by PPO-Lag and TRPO-Lag): ``lambda`` is a parameter
  moved by Adam (lr 0.035, initial value 0.001) on the loss ``-lambda * (J_C - d)``, once per epoch, with
  ``J_C`` the epoch's mean episode cost; it is then clamped to ``[0, upper_bound]``. So ``lambda`` grows
  while the cost is over the limit and shrinks while it is under.
* :class:`PIDLagrange` (Stooke, Achiam, Abbeel 2020, as OmniSafe's ``PIDLagrangian``):
  ``lambda = max(0, K_p * EMA(J_C - d) + I + K_d * max(0, EMA(J_C)_now - EMA(J_C)_{delay ago}))`` with the
  integral ``I = max(0, I + K_i * (J_C - d))``; damps the oscillation of the gradient-ascent multiplier.

Both give the policy its penalised advantage :func:`penalised_advantage`
``A = (A_R - lambda * A_C) / (1 + lambda)``.
"""

from __future__ import annotations

import copy
from collections import deque
from typing import Any, Protocol

import torch

__all__ = ["Lagrange", "Multiplier", "PIDLagrange", "penalised_advantage"]


class Multiplier(Protocol):
    """What the Lagrangian algorithms need of a multiplier."""

    cost_limit: float

    @property
    def value(self) -> float: ...

    def update(self, mean_episode_cost: float) -> float: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def penalised_advantage(adv_r: torch.Tensor, adv_c: torch.Tensor, lam: float) -> torch.Tensor:
    """``(A_R - lambda * A_C) / (1 + lambda)``: the advantage of the Lagrangian, rescaled to stay O(1)."""
    return (adv_r - lam * adv_c) / (1.0 + lam)


class Lagrange:
    """The multiplier of OmniSafe's PPO-Lag: Adam ascent on ``lambda * (J_C - d)``, clamped at 0."""

    def __init__(
        self,
        cost_limit: float = 25.0,
        init: float = 0.001,
        lr: float = 0.035,
        upper_bound: float | None = None,
        beta2: float = 0.999,
    ) -> None:
        self.cost_limit = float(cost_limit)
        self.upper_bound = upper_bound
        self.multiplier = torch.nn.Parameter(torch.as_tensor(max(float(init), 0.0), dtype=torch.float64))
        self.optimizer = torch.optim.Adam([self.multiplier], lr=lr, betas=(0.9, beta2))

    @property
    def value(self) -> float:
        return float(self.multiplier.item())

    def update(self, mean_episode_cost: float) -> float:
        """One Adam step on ``loss = -lambda * (J_C - d)``, then the projection onto ``[0, upper]``."""
        self.optimizer.zero_grad()
        loss = -self.multiplier * (float(mean_episode_cost) - self.cost_limit)
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():
            self.multiplier.clamp_(min=0.0, max=self.upper_bound)
        return self.value

    def state_dict(self) -> dict[str, Any]:
        return {"multiplier": self.multiplier.detach().clone(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        with torch.no_grad():
            self.multiplier.copy_(state["multiplier"])
        self.optimizer.load_state_dict(copy.deepcopy(state["optimizer"]))  # torch may share tensors


class PIDLagrange:
    """PID-controlled multiplier (Stooke et al. 2020): proportional, integral and derivative on the cost."""

    def __init__(
        self,
        cost_limit: float = 25.0,
        kp: float = 0.1,
        ki: float = 0.01,
        kd: float = 0.01,
        d_delay: int = 10,
        ema_alpha_p: float = 0.95,
        ema_alpha_d: float = 0.95,
        init: float = 0.001,
        upper_bound: float = 100.0,
    ) -> None:
        self.cost_limit = float(cost_limit)
        self.kp, self.ki, self.kd = kp, ki, kd
        self.alpha_p, self.alpha_d = ema_alpha_p, ema_alpha_d
        self.upper_bound = upper_bound
        self.d_delay = d_delay
        self.integral = float(init)
        self.delta_p = 0.0
        self.cost_d = 0.0
        self.cost_ds: deque[float] = deque([0.0], maxlen=d_delay)
        self.penalty = max(0.0, float(init))

    @property
    def value(self) -> float:
        return self.penalty

    def update(self, mean_episode_cost: float) -> float:
        delta = float(mean_episode_cost) - self.cost_limit
        self.integral = max(0.0, self.integral + self.ki * delta)  # I: the accumulated violation
        self.delta_p = self.alpha_p * self.delta_p + (1 - self.alpha_p) * delta  # P: smoothed violation
        self.cost_d = self.alpha_d * self.cost_d + (1 - self.alpha_d) * float(mean_episode_cost)
        pid_d = max(0.0, self.cost_d - self.cost_ds[0])  # D: only a rising cost raises lambda
        self.penalty = min(
            max(0.0, self.kp * self.delta_p + self.integral + self.kd * pid_d), self.upper_bound
        )
        self.cost_ds.append(self.cost_d)
        return self.penalty

    def state_dict(self) -> dict[str, Any]:
        return {
            "integral": self.integral,
            "delta_p": self.delta_p,
            "cost_d": self.cost_d,
            "cost_ds": list(self.cost_ds),
            "penalty": self.penalty,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.integral = float(state["integral"])
        self.delta_p = float(state["delta_p"])
        self.cost_d = float(state["cost_d"])
        self.cost_ds = deque((float(x) for x in state["cost_ds"]), maxlen=self.d_delay)
        self.penalty = float(state["penalty"])
