"""Where a run's cost comes from: the env's ``info["cost"]``, or the spec.

The ``cost`` setting (:data:`s3formal.rl.config.COSTS`):

* ``env``: the env's ``info["cost"]`` (an error when the env reports none: a Lagrangian method would
  silently train on 0);
* ``spec``: 1 for each step whose real next state violates the spec, else 0;
* ``spec-graded``: ``1 - exp(-dist / constraint_scale)``, ``dist`` the distance from the next state to the
  states that satisfy the spec (s3formal.distance): 0 exactly when satisfied, growing towards 1 with the
  distance, 1 for a state with no satisfying state near it (``dist = inf``, or a NaN state);
* ``auto`` (the default): the env's when it reports one, else the spec's ``spec``, else (no spec) none.

The choice is resolved once, when a run starts, and recorded in ``config.json`` as ``cost_source``
(``env``, ``spec``, ``spec-graded`` or ``none``); a resumed run keeps it. Whether an env reports a cost is
probed on a separate instance (one reset and one step), so the training envs' random streams are untouched.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from s3formal.errors import ConfigError
from s3formal.eval.evaluator import CompiledSpec
from s3formal.rl.buffer import RolloutBuffer
from s3formal.rl.config import LAGRANGIAN, TrainConfig
from s3formal.rl.constraint import SpecReward

__all__ = ["COST_SOURCES", "SpecCost", "blank_missing", "cost_source", "describe", "env_reports_cost"]

COST_SOURCES = ("env", "spec", "spec-graded", "none")
_DESCRIPTION = {
    "env": "env (the env's info['cost'])",
    "spec": "spec (1 per step that violates the spec)",
    "spec-graded": "spec-graded (1 - exp(-dist / constraint_scale), dist to the spec's safe states)",
    "none": "none (the env reports no info['cost'] and there is no spec)",
}


def describe(source: str) -> str:
    """A few words on a cost source, for messages."""
    return _DESCRIPTION[source]


def env_reports_cost(env_id: str, env_kwargs: dict[str, Any], seed: int) -> bool:
    """Whether the env puts ``cost`` into ``info`` (at reset or after one random step)."""
    import gymnasium as gym

    env = gym.make(env_id, **env_kwargs)
    try:
        _, info = env.reset(seed=seed)
        if "cost" in info:
            return True
        env.action_space.seed(seed)
        *_, info = env.step(env.action_space.sample())
        return "cost" in info
    finally:
        env.close()


def cost_source(cfg: TrainConfig, env_has_cost: bool) -> str:
    """The cost source of a new run (one of :data:`COST_SOURCES`); errors name the ``cost`` field."""
    has_spec = cfg.spec is not None
    if cfg.cost == "env" and not env_has_cost:
        raise ConfigError(
            f"cost: 'env' but {cfg.env_id} reports no info['cost']; "
            + ("use cost = spec (or auto) to take it from the spec" if has_spec else "give a --spec")
        )
    auto = "env" if env_has_cost else ("spec" if has_spec else "none")
    source = auto if cfg.cost == "auto" else cfg.cost
    if source == "none" and cfg.method in LAGRANGIAN:
        raise ConfigError(
            f"cost: {cfg.method} trains on a cost, but {cfg.env_id} reports no info['cost'] and there is "
            "no spec to take it from: give --spec FILE.s3"
        )
    return source


class SpecCost:
    """Replaces a rollout's costs by the spec's, for the ``spec`` and ``spec-graded`` sources."""

    def __init__(self, source: str, scale: float) -> None:
        self.source = source
        self.graded = SpecReward("graded", scale) if source == "spec-graded" else None

    def apply(self, buf: RolloutBuffer, spec: CompiledSpec, next_obs: torch.Tensor) -> None:
        """Set ``buf.costs`` from ``buf.next_holds`` (``spec``) or the distance of ``next_obs``."""
        if self.source not in ("spec", "spec-graded"):
            return
        assert buf.next_holds is not None
        if self.graded is None:
            cost = (~buf.next_holds).float()
        else:
            r_c = self.graded(spec, next_obs, buf.layouts or {})
            cost = (1.0 - r_c).float().reshape(buf.next_holds.shape)
        buf.costs = cost * buf.valid


Row = tuple[int, float, float, int, float]  # one metrics.csv row: step, return, cost, length, satisfaction


def blank_missing(rows: list[Row], no_cost: bool, no_spec: bool) -> list[Row]:
    """The episode rows with NaN for a cost (source ``none``) or a satisfaction rate (no spec) that the run
    does not have."""
    if not (no_cost or no_spec):
        return rows
    nan = math.nan
    return [(s, r, nan if no_cost else c, n, nan if no_spec else sat) for s, r, c, n, sat in rows]
