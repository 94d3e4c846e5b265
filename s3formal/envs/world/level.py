"""World levels as data: TOML files read with :mod:`tomllib` and checked field by field.

A bare level name such as ``"goal1"`` is looked up as ``<envs dir>/world/<name>.toml``, where ``<envs dir>``
is the environment variable ``S3FORMAL_ENVS_DIR`` if it is set and otherwise the data shipped with the
package (the repository's ``envs/`` folder; see :mod:`s3formal.envs.data`). A string containing a path
separator or ending in ``.toml`` (or a :class:`pathlib.Path`) is read as a file path. The format is
documented field by field in ``docs/env-worlds.md``; every mistake raises :class:`LevelError` naming the
file and the field.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, fields
from functools import lru_cache
from pathlib import Path
from typing import Any

from s3formal.envs.data import ENVS_DIR_VARIABLE, envs_dir
from s3formal.envs.world.schema import Area, LevelError, Point2, Reader, area, show
from s3formal.envs.world.sections import (
    CONFIGS,
    OBJECT_KINDS,
    TASKS,
    BoxSpec,
    GoalSpec,
    LidarSpec,
    ObjectSpec,
    RewardSpec,
    box_section,
    goal_section,
    inside,
    lidar_section,
    objects_section,
    robot_section,
)

__all__ = [
    "CONFIGS",
    "ENVS_DIR_VARIABLE",
    "OBJECT_KINDS",
    "TASKS",
    "BoxSpec",
    "GoalSpec",
    "Level",
    "LevelError",
    "LidarSpec",
    "ObjectSpec",
    "RewardSpec",
    "envs_dir",
    "level_path",
    "load_level",
]


@dataclass(frozen=True)
class Level:
    """A parsed level file. ``objects`` holds every set the file declares, in :data:`OBJECT_KINDS` order."""

    name: str
    source: str
    task: str
    robot: str
    episode_limit: int
    half_size: float
    dt: float
    substeps: int
    damping: float
    extents: Area
    margin: float
    max_tries: int
    robot_keepout: float
    robot_location: Point2 | None
    robot_heading: float | None
    robot_params: dict[str, dict[str, float]]
    goal: GoalSpec
    box: BoxSpec | None
    reward: RewardSpec
    lidar: LidarSpec
    objects: dict[str, ObjectSpec]
    description: str = ""

    def active(self, config: str) -> dict[str, ObjectSpec]:
        """The object sets present in a constraint configuration (``"static"`` or ``"static_moving"``)."""
        return {k: o for k, o in self.objects.items() if config in o.configs and o.count > 0}


def level_path(level: str | Path) -> Path:
    """Where a level name or path points: ``<envs dir>/world/<name>.toml`` for a bare name."""
    text = str(level)
    if isinstance(level, Path) or os.sep in text or "/" in text or text.endswith(".toml"):
        return Path(level)
    return envs_dir() / "world" / f"{text}.toml"


def load_level(level: str | Path) -> Level:
    """Read and check a level file (cached per path and modification time)."""
    path = level_path(level)
    try:
        stamp = path.stat().st_mtime_ns
    except OSError as exc:
        hint = f" (set {ENVS_DIR_VARIABLE} to the folder that holds world/)" if not path.is_absolute() else ""
        raise LevelError(str(path), None, f"cannot read level file: {exc.strerror or exc}{hint}") from None
    return _load_cached(str(path), stamp)


@lru_cache(maxsize=64)
def _load_cached(source: str, _stamp: int) -> Level:
    try:
        with open(source, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise LevelError(source, None, f"not valid TOML: {exc}") from None
    except OSError as exc:
        raise LevelError(source, None, f"cannot read level file: {exc.strerror or exc}") from None
    return parse_level(data, source=source, default_name=Path(source).stem)


_TOP_KEYS = {
    "format",
    "name",
    "description",
    "task",
    "episode_limit",
    "arena",
    "physics",
    "placement",
    "robot",
    "reward",
    "goal",
    "box",
    "lidar",
    "objects",
}


def parse_level(data: dict[str, Any], source: str = "<level>", default_name: str = "level") -> Level:
    """Check a level's parsed TOML table and build a :class:`Level`."""
    top = Reader(source, data)
    top.check_keys(_TOP_KEYS)
    top.integer("format", 1, lo=1, hi=1)
    name = top.table.get("name", default_name)
    description = top.table.get("description", "")
    for key, val in (("name", name), ("description", description)):
        if not isinstance(val, str):
            raise top.fail(key, f"must be a string, got {show(val)}")
    task = top.choice("task", None, TASKS)
    episode_limit = top.integer("episode_limit", 1000, lo=1)

    arena = top.sub("arena")
    arena.check_keys({"half_size"})
    half = arena.num("half_size", 2.0, lo=0.5, hi=50.0)

    phys = top.sub("physics")
    phys.check_keys({"dt", "substeps", "damping"})
    dt = phys.num("dt", 0.02, lo=0.0, hi=1.0, strict=True)
    substeps = phys.integer("substeps", 1, lo=1, hi=100)
    damping = phys.num("damping", 1.0, lo=0.0, hi=1.0)

    place = top.sub("placement")
    place.check_keys({"extents", "margin", "max_tries"})
    extents = area(source, place.table.get("extents", [-1.0, -1.0, 1.0, 1.0]), place.path("extents"))
    inside(place, "extents", [extents], half)
    margin = place.num("margin", 0.0, lo=0.0)
    max_tries = place.integer("max_tries", 1000, lo=1)

    robot, robot_keepout, robot_location, heading, robot_params = robot_section(top)

    rew = top.sub("reward")
    rew.check_keys({f.name for f in fields(RewardSpec)})
    reward = RewardSpec(**{f.name: rew.num(f.name, getattr(RewardSpec, f.name)) for f in fields(RewardSpec)})
    if reward.clip <= 0:
        raise rew.fail("clip", f"must be > 0, got {reward.clip}")

    goal = goal_section(top)
    box = box_section(top, task)

    lidar = lidar_section(top)

    objects = objects_section(top, half, task, goal, box)
    return Level(
        name=name,
        source=source,
        task=task,
        robot=robot,
        episode_limit=episode_limit,
        half_size=half,
        dt=dt,
        substeps=substeps,
        damping=damping,
        extents=extents,
        margin=margin,
        max_tries=max_tries,
        robot_keepout=robot_keepout,
        robot_location=robot_location,
        robot_heading=heading,
        robot_params=robot_params,
        goal=goal,
        box=box,
        reward=reward,
        lidar=lidar,
        objects=objects,
        description=description,
    )
