"""The data of an experiment configuration: methods, envs, scales, the values figure, trials.

Frozen dataclasses built by :func:`s3formal.experiments.config.parse_experiment` (which re-exports them).
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from typing import Any

from s3formal.errors import ConfigError

__all__ = [
    "KINDS",
    "RESERVED",
    "REWARD_MODES",
    "EnvEntry",
    "ExperimentConfig",
    "MethodEntry",
    "Scale",
    "Trial",
    "ValuesConfig",
]

KINDS = ("train", "values")
REWARD_MODES = ("graded", "binary", "margin")
# TrainConfig fields a sweep sets itself, per trial: overriding them in a config is an error.
RESERVED = ("env_id", "spec", "method", "seed", "total_steps", "out")
_TOP_KEYS = {
    "name",
    "description",
    "kind",
    "methods",
    "envs",
    "seeds",
    "eval_episodes",
    "reward_mode",
    "baseline",
    "train",
    "scale",
    "values",
}
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")


@dataclass(frozen=True)
class MethodEntry:
    """One column of the sweep: a training method under a name, with its own TrainConfig overrides."""

    name: str
    method: str
    train: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class EnvEntry:
    """One environment: gymnasium id, spec file (absolute), and per-env overrides."""

    id: str
    spec: str
    name: str
    agent: str | None = None  # Point, Car, Doggo (inferred from a world id)
    setting: str | None = None  # "static" or "static+moving" (inferred from a world id)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    train: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Scale:
    """A size of the sweep: env steps per trial, evaluation episodes, optionally fewer seeds."""

    name: str
    steps: int
    episodes: int
    seeds: tuple[int, ...] | None = None
    train: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ValuesConfig:
    """The value-function figure (``kind = "values"``): value iteration on the slippery grid, no training."""

    layout: str = "bridge"
    lb: tuple[float, ...] = (1.0,)
    gamma: float = 0.95
    p_intended: float = 0.85


@dataclass(frozen=True)
class Trial:
    """One training run of the sweep and its evaluation."""

    method: str  # the MethodEntry's name
    env: str  # the EnvEntry's name
    seed: int
    config: dict[str, Any]  # TrainConfig fields, without ``out``
    eval_episodes: int
    agent: str | None = None
    setting: str | None = None

    @property
    def key(self) -> str:
        return f"{self.method}__{self.env}__s{self.seed}"


@dataclass(frozen=True)
class ExperimentConfig:
    name: str
    kind: str
    path: str
    description: str = ""
    methods: tuple[MethodEntry, ...] = ()
    envs: tuple[EnvEntry, ...] = ()
    seeds: tuple[int, ...] = (0,)
    eval_episodes: int = 10
    reward_mode: str = "graded"
    baseline: str | None = "ppo"
    train: dict[str, Any] = field(default_factory=dict)
    scales: dict[str, Scale] = field(default_factory=dict)
    values: ValuesConfig | None = None

    def scale(self, name: str) -> Scale:
        if name not in self.scales:
            known = ", ".join(sorted(self.scales)) or "none"
            raise ConfigError(f"scale: {self.path} has no [scale.{name}] (defined: {known})")
        return self.scales[name]

    def trials(self, scale: str) -> list[Trial]:
        """The grid seeds x methods x envs at ``scale``, seed-major, so that a sweep stopped part way has
        every method and env at the first seeds rather than all seeds of a few methods (empty for
        ``kind = "values"``)."""
        if self.kind != "train":
            return []
        sc = self.scale(scale)
        seeds = sc.seeds if sc.seeds is not None else self.seeds
        episodes = sc.episodes
        out: list[Trial] = []
        for s in seeds:
            for m in self.methods:
                for e in self.envs:
                    out.append(
                        Trial(
                            m.name, e.name, s, self._trial_config(m, e, sc, s), episodes, e.agent, e.setting
                        )
                    )
        return out

    def _trial_config(self, m: MethodEntry, e: EnvEntry, sc: Scale, seed: int) -> dict[str, Any]:
        d: dict[str, Any] = {}
        if m.method == "system3":
            d["constraint_reward"] = self.reward_mode
        for src in (self.train, sc.train, e.train, m.train):
            d.update(src)
        d["env_kwargs"] = {**d.get("env_kwargs", {}), **e.env_kwargs}
        d.update(env_id=e.id, spec=e.spec, method=m.method, seed=seed, total_steps=sc.steps)
        return d

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
