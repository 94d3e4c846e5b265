"""The layout of a world env's observation vector: which entries hold what, and their bounds.

The proprioception of the robot (:data:`STATE_LABELS`, then the robot's own entries), then one lidar ring per
observed point group, in the order goal, box, then every object set the level declares (see
:mod:`s3formal.envs.world.env` for the table).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from s3formal.envs.world.level import OBJECT_KINDS, Level, ObjectSpec
from s3formal.envs.world.robot import Robot

__all__ = ["ACC_BOUND", "RATE_BOUND", "STATE_LABELS", "VEL_BOUND", "ObsLayout", "observation_layout"]

STATE_LABELS = (
    "x",
    "y",
    "vx",
    "vy",
    "cos_yaw",
    "sin_yaw",
    "acc_forward",
    "acc_left",
    "vel_forward",
    "vel_left",
    "gyro",
)
#: bounds of the observation (values are clipped to them; the physics stays far inside in normal operation)
VEL_BOUND, ACC_BOUND, RATE_BOUND = 20.0, 2000.0, 200.0


@dataclass(frozen=True)
class ObsLayout:
    """Where each point group sits among the lidar points, and where each entry sits in the observation."""

    slices: dict[str, slice]  # each point group's rows among the ``n_points`` lidar points
    n_points: int
    counts: tuple[int, ...]  # points per group, in group order (0 for an inactive set)
    observed: tuple[bool, ...]  # whether each group has a lidar ring
    layout: dict[str, tuple[int, int]]  # a name's [start, stop) in the observation
    labels: tuple[str, ...]  # one per observation entry
    n_extra: int  # robot-specific proprioception entries
    lidar0: int  # the first lidar entry
    low: NDArray[np.float64]
    high: NDArray[np.float64]

    @property
    def dim(self) -> int:
        return len(self.labels)


def observation_layout(level: Level, robot: Robot, active: Mapping[str, ObjectSpec]) -> ObsLayout:
    """The observation layout of ``level`` with ``robot`` and the active object sets ``active``."""
    # point groups: goal, box, then every set the file declares (count > 0), active or not
    groups: list[tuple[str, int, bool]] = [("goal", 1, True)]
    if level.task == "push":
        groups.append(("box", 1, True))
    for kind in OBJECT_KINDS:
        spec = level.objects.get(kind)
        if spec is not None and spec.count > 0:
            groups.append((kind, spec.count if kind in active else 0, spec.lidar))
    slices: dict[str, slice] = {}
    start = 0
    for gname, count, _ in groups:
        slices[gname] = slice(start, start + count)
        start += count
    labels = list(STATE_LABELS) + robot.extra_labels()
    n_extra = len(robot.extra_labels())
    lidar0 = len(labels)
    layout = {
        "pos": (0, 2),
        "vel": (2, 4),
        "heading": (4, 6),
        "accelerometer": (6, 8),
        "velocimeter": (8, 10),
        "gyro": (10, 11),
    }
    if n_extra:
        layout["joint_pos"] = (11, 11 + n_extra // 2)
        layout["joint_vel"] = (11 + n_extra // 2, 11 + n_extra)
    k = lidar0
    bins = level.lidar.num_bins
    for gname, _, observed in groups:
        if observed:
            layout[f"lidar_{gname}"] = (k, k + bins)
            labels += [f"lidar_{gname}_{b}" for b in range(bins)]
            k += bins
    bound = (
        [level.half_size + 1.0] * 2
        + [VEL_BOUND] * 2
        + [1.0] * 2
        + [ACC_BOUND] * 2
        + [VEL_BOUND] * 2
        + [RATE_BOUND]
        + [math.pi] * (n_extra // 2)
        + [RATE_BOUND] * (n_extra // 2)
    )
    high = np.ones(k)
    high[:lidar0] = bound
    low = -high
    low[lidar0:] = 0.0
    return ObsLayout(
        slices,
        start,
        tuple(c for _, c, _ in groups),
        tuple(o for _, _, o in groups),
        layout,
        tuple(labels),
        n_extra,
        lidar0,
        low,
        high,
    )
