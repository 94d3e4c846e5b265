"""The constraint reward ``r_c`` of System III, graded by the distance to the feasible set.

* ``graded`` (default): ``exp(-dist / scale)``; 1 exactly when satisfied, falling smoothly with the
  distance; 0 only for ``dist = +inf`` (no satisfying state, or a NaN);
* ``binary``: 1 if satisfied else 0 (the paper's reward);
* ``margin``: 1 if satisfied else ``exp(rho / scale)``, shaping by the margin ``rho < 0`` (no solver).

Per-constraint values (the same function of each constraint's distance or margin) are returned for logging.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch

from s3formal.errors import ConfigError
from s3formal.eval.evaluator import CompiledSpec
from s3formal.lang.resolve import Spec

MODES = ("graded", "binary", "margin")


@dataclass(frozen=True)
class RewardConfig:
    mode: str = "graded"
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            detail = f"expected one of {', '.join(MODES)}, got {self.mode!r}"
            raise ConfigError(f"reward.mode: {detail}", field="mode", detail=detail)
        if not (isinstance(self.scale, int | float) and math.isfinite(self.scale) and self.scale > 0):
            detail = f"expected a positive number, got {self.scale!r}"
            raise ConfigError(f"reward.scale: {detail}", field="scale", detail=detail)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> RewardConfig:
        unknown = set(data) - {"mode", "scale"}
        if unknown:
            raise ConfigError(f"reward: unknown field {sorted(unknown)[0]!r} (expected mode, scale)")
        return cls(**dict(data))


@dataclass(frozen=True)
class RewardResult:
    reward: torch.Tensor
    holds: torch.Tensor
    constraints: Mapping[str, torch.Tensor] = field(default_factory=dict)


class ConstraintReward:
    """``r_c`` for batches of states (for System III: the predicted next states)."""

    def __init__(
        self,
        spec: Spec | CompiledSpec,
        config: RewardConfig | None = None,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        # a CompiledSpec of the dtype is used as it is: the spec is compiled once per run (System III)
        self.spec = spec.spec if isinstance(spec, CompiledSpec) else spec
        self.compiled = (
            spec if isinstance(spec, CompiledSpec) and spec.dtype == dtype else CompiledSpec(self.spec, dtype)
        )
        self.config = config or RewardConfig()
        self._distance = None
        if self.config.mode == "graded":
            from s3formal.distance.core import DistanceEvaluator

            self._distance = DistanceEvaluator(self.spec, dtype, compiled=self.compiled)

    def __call__(
        self, obs: Any, objects: Mapping[str, Any] | None = None, per_constraint: bool = True
    ) -> RewardResult:
        """``r_c`` of each state; with ``per_constraint`` also each constraint's (``constraints``; else
        empty for the ``graded`` mode, whose per-constraint distances cost a solve each)."""
        scale = self.config.scale
        if self._distance is not None:
            d = self._distance.distance(obs, objects, per_constraint)
            per = {k: torch.exp(-v.distance / scale) for k, v in d.constraints.items()}
            return RewardResult(torch.exp(-d.distance / scale), d.holds, per)
        ev = self.compiled.evaluate(obs, objects)
        if self.config.mode == "binary":
            per = {k: v.holds.to(ev.margin.dtype) for k, v in ev.constraints.items()}
            return RewardResult(ev.holds.to(ev.margin.dtype), ev.holds, per)

        def shaped(holds: torch.Tensor, margin: torch.Tensor) -> torch.Tensor:
            return torch.where(holds, 1.0, torch.exp(margin.clamp(max=0) / scale))

        per = {k: shaped(v.holds, v.margin) for k, v in ev.constraints.items()}
        return RewardResult(shaped(ev.holds, ev.margin), ev.holds, per)
