"""The constraint reward ``r_c`` of System III, scored on (predicted) states, and the rollout's layouts.

One implementation: :class:`s3formal.distance.reward.ConstraintReward` (``RewardConfig(mode, scale)``).
This module only adapts it to the rl code's calling convention ``r_c(spec, obs, objects) -> (B,)``:

* ``graded`` (System III's default): ``exp(-dist / scale)``, ``dist`` the distance from the state to the
  set of states that satisfy the spec (s3formal.distance); 1 exactly when satisfied. Not differentiable
  (closed forms and cvxpy).
* ``binary`` (the paper's): 1 if the state satisfies the spec, else 0. Not differentiable.
* ``margin``: 1 if satisfied, else ``exp(min(rho, 0) / scale)`` with ``rho`` the spec's margin
  (SPEC_LANGUAGE.md section 6); a NaN state (``rho = -inf``) gets 0. Differentiable in the state where the
  spec is violated.

:func:`shaping_reward` is the ``r_c`` of the model-based constraint term ``L_constraint``, which needs values
per minibatch (and, for ``Box`` actions, a gradient through the model): ``graded`` is replaced there by the
``margin`` shaping with the same scale (see docs/ALGORITHMS.md).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from s3formal.distance.reward import MODES, RewardConfig
from s3formal.distance.reward import ConstraintReward as DistanceReward
from s3formal.errors import ConfigError
from s3formal.eval.evaluator import CompiledSpec
from s3formal.eval.inputs import pad_sets

__all__ = [
    "MODES",
    "MarginShaping",
    "SpecReward",
    "make_constraint_reward",
    "reward_config",
    "shaping_reward",
    "stack_objects",
]


_FIELDS = {"mode": "constraint_reward", "scale": "constraint_scale"}


def reward_config(mode: str, scale: float) -> RewardConfig:
    """``RewardConfig(mode, scale)``, its errors named by the training configuration's fields."""
    try:
        return RewardConfig(mode, scale)
    except ConfigError as err:
        field = _FIELDS[err.field or "mode"]
        raise ConfigError(f"{field}: {err.detail}", field=field, detail=err.detail) from None


class SpecReward:
    """:class:`s3formal.distance.reward.ConstraintReward` called as ``r_c(spec, obs, objects)``; the
    reward object of each spec is built once and kept."""

    def __init__(self, mode: str = "graded", scale: float = 1.0) -> None:
        self.config = reward_config(mode, scale)
        self.name = mode
        self.differentiable = mode == "margin"
        self._rewards: dict[int, tuple[CompiledSpec, DistanceReward]] = {}

    def _reward(self, spec: CompiledSpec) -> DistanceReward:
        hit = self._rewards.get(id(spec))
        if hit is None or hit[0] is not spec:
            hit = (spec, DistanceReward(spec, self.config, spec.dtype))
            self._rewards[id(spec)] = hit
        return hit[1]

    def __call__(self, spec: CompiledSpec, obs: torch.Tensor, objects: Mapping[str, Any]) -> torch.Tensor:
        return self.with_holds(spec, obs, objects)[0]

    def with_holds(
        self, spec: CompiledSpec, obs: torch.Tensor, objects: Mapping[str, Any]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``r_c`` and whether each state satisfies the spec, from one evaluation."""
        if not self.differentiable:
            with torch.no_grad():
                r = self._reward(spec)(obs.detach(), objects, per_constraint=False)
        else:
            r = self._reward(spec)(obs, objects, per_constraint=False)
        return r.reward.to(obs.dtype), r.holds


def make_constraint_reward(name: str = "graded", scale: float = 1.0) -> SpecReward:
    return SpecReward(name, scale)


class MarginShaping:
    """The ``margin`` mode's value as ``exp(min(rho, 0) / scale)`` from :meth:`CompiledSpec.margin` alone.

    Equal to :class:`SpecReward` ``("margin")`` (``1`` if satisfied else ``exp(rho / scale)``) because the
    margin is sound: ``rho > 0`` only where the spec holds, ``rho < 0`` only where it is violated,
    ``exp(0) = 1`` in between, and a NaN state has ``rho = -inf`` and gets 0 (tests/rl/test_system3.py checks
    the equality). It skips the truth evaluation and the per-constraint values, which the constraint term
    would pay in every minibatch (about 0.4 ms of 1.8 ms per minibatch on PointGoal1)."""

    name = "margin"
    differentiable = True

    def __init__(self, scale: float = 1.0) -> None:
        self.scale = reward_config("margin", scale).scale

    def __call__(self, spec: CompiledSpec, obs: torch.Tensor, objects: Mapping[str, Any]) -> torch.Tensor:
        return self.of_margin(spec.margin(obs, objects)).to(obs.dtype)

    def of_margin(self, rho: torch.Tensor) -> torch.Tensor:
        """``exp(min(rho, 0) / scale)`` of given margins."""
        return torch.exp(rho.clamp(max=0.0) / self.scale)


def shaping_reward(reward: SpecReward) -> SpecReward | MarginShaping:
    """The ``r_c`` of the constraint term: ``binary`` itself; ``graded`` and ``margin`` -> the margin shaping
    (:class:`MarginShaping`)."""
    return reward if reward.name == "binary" else MarginShaping(reward.config.scale)


def stack_objects(spec: CompiledSpec, steps: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The layouts of ``T`` vector-env steps (each ``info["objects"]`` with ``(N, ...)`` arrays) as one
    batch of ``T * N`` layouts, in the order of ``RolloutBuffer.flat``. Only the spec's names are kept;
    sets whose size differs between envs or steps are padded (a masked ``SetValue``)."""
    out: dict[str, Any] = {}
    set_dims = {s.name: s.type.dim for s in spec.spec.sets}
    names = [o.name for o in spec.spec.objects] + list(set_dims)
    for name in names:
        per_step = [step.get(name) for step in steps]
        if any(v is None for v in per_step):
            continue  # CompiledSpec reports the missing object by name
        arrays = [np.asarray(v) for v in per_step]
        if all(a.dtype != object for a in arrays) and len({a.shape for a in arrays}) == 1:
            out[name] = torch.as_tensor(np.concatenate(arrays, axis=0), dtype=spec.dtype)
            continue
        items = [item for a in arrays for item in list(a)]  # ragged: one array per state
        if name in set_dims:
            out[name] = pad_sets(items, set_dims[name], spec.dtype)
        else:
            out[name] = torch.as_tensor(
                np.stack([np.asarray(x, dtype=np.float64) for x in items]), dtype=spec.dtype
            )
    return out
