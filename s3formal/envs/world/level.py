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
from s3formal.envs.world.robots import ROBOT_PARAMS
from s3formal.envs.world.schema import Area, LevelError, Point2, Reader, area, show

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

TASKS = ("goal", "button", "push")
CONFIGS = ("static", "static_moving")
#: Object sets in placement order (gremlins last, so that the two configs share every other position).
OBJECT_KINDS = ("buttons", "hazards", "vases", "pillars", "gremlins")


@dataclass(frozen=True)
class ObjectSpec:
    """One object set of a level (``[objects.<kind>]``). Unused fields keep their defaults."""

    kind: str
    count: int = 0
    size: float = 0.1
    keepout: float = 0.2
    placements: tuple[Area, ...] | None = None
    locations: tuple[Point2, ...] = ()
    lidar: bool = True
    constrained: bool = True
    configs: tuple[str, ...] = CONFIGS
    cost: float = 1.0
    velocity_cost: float = 1.0
    velocity_threshold: float = 1e-4
    mass: float = 0.5
    friction: float = 2.0
    travel: float = 0.3
    speed: float = 1.0
    resampling_delay: int = 10


#: Safety-Gym's defaults per object set (sizes in metres); a level file overrides any of them.
OBJECT_DEFAULTS: dict[str, dict[str, Any]] = {
    "hazards": {"size": 0.2, "keepout": 0.4},
    "vases": {"size": 0.1, "keepout": 0.15},
    "pillars": {"size": 0.2, "keepout": 0.3},
    "buttons": {"size": 0.1, "keepout": 0.2},
    "gremlins": {"size": 0.1, "keepout": 0.5, "travel": 0.3, "speed": 1.0},
}
_COMMON_KEYS = {
    "count",
    "size",
    "keepout",
    "placements",
    "locations",
    "lidar",
    "constrained",
    "configs",
    "cost",
}
_KIND_KEYS = {
    "hazards": _COMMON_KEYS,
    "pillars": _COMMON_KEYS,
    "vases": _COMMON_KEYS | {"velocity_cost", "velocity_threshold", "mass", "friction"},
    "buttons": _COMMON_KEYS | {"resampling_delay"},
    "gremlins": _COMMON_KEYS | {"travel", "speed"},
}


@dataclass(frozen=True)
class GoalSpec:
    size: float = 0.3
    keepout: float = 0.305
    location: Point2 | None = None
    relocate: bool = True
    placements: tuple[Area, ...] | None = None


@dataclass(frozen=True)
class BoxSpec:
    size: float = 0.2
    keepout: float = 0.2
    location: Point2 | None = None
    mass: float = 1.0
    friction: float = 2.0
    placements: tuple[Area, ...] | None = None


@dataclass(frozen=True)
class RewardSpec:
    distance: float = 1.0
    goal: float = 1.0
    box: float = 1.0
    box_null_dist: float = 2.0
    clip: float = 10.0


@dataclass(frozen=True)
class LidarSpec:
    num_bins: int = 16
    mode: str = "exp"
    exp_gain: float = 1.0
    max_dist: float = 3.0
    alias: bool = True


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
    _inside(place, "extents", [extents], half)
    margin = place.num("margin", 0.0, lo=0.0)
    max_tries = place.integer("max_tries", 1000, lo=1)

    rob = top.sub("robot")
    rob.check_keys({"name", "keepout", "location", "heading", *ROBOT_PARAMS})
    robot = rob.choice("name", "point", tuple(ROBOT_PARAMS))
    robot_keepout = rob.num("keepout", 0.4, lo=0.0)
    robot_location = rob.point("location")
    heading = rob.num("heading", 0.0) if "heading" in rob.table else None
    robot_params: dict[str, dict[str, float]] = {}
    for rname, cls in ROBOT_PARAMS.items():
        sub = rob.sub(rname)
        known = {f.name for f in fields(cls)}
        sub.check_keys(known)
        robot_params[rname] = {k: sub.num(k, 0.0, lo=0.0, strict=True) for k in sub.table}

    rew = top.sub("reward")
    rew.check_keys({f.name for f in fields(RewardSpec)})
    reward = RewardSpec(**{f.name: rew.num(f.name, getattr(RewardSpec, f.name)) for f in fields(RewardSpec)})
    if reward.clip <= 0:
        raise rew.fail("clip", f"must be > 0, got {reward.clip}")

    g = top.sub("goal")
    g.check_keys({"size", "keepout", "location", "relocate", "placements"})
    goal = GoalSpec(
        size=g.num("size", 0.3, lo=0.0, strict=True),
        keepout=g.num("keepout", 0.305, lo=0.0),
        location=g.point("location"),
        relocate=g.boolean("relocate", True),
        placements=g.areas("placements"),
    )

    box: BoxSpec | None = None
    if task == "push" or "box" in top.table:
        b = top.sub("box")
        b.check_keys({"size", "keepout", "location", "mass", "friction", "placements"})
        box = BoxSpec(
            size=b.num("size", 0.2, lo=0.0, strict=True),
            keepout=b.num("keepout", 0.2, lo=0.0),
            location=b.point("location"),
            mass=b.num("mass", 1.0, lo=0.0, strict=True),
            friction=b.num("friction", 2.0, lo=0.0),
            placements=b.areas("placements"),
        )

    lid = top.sub("lidar")
    lid.check_keys({f.name for f in fields(LidarSpec)})
    lidar = LidarSpec(
        num_bins=lid.integer("num_bins", 16, lo=1, hi=1024),
        mode=lid.choice("mode", "exp", ("exp", "linear")),
        exp_gain=lid.num("exp_gain", 1.0, lo=0.0, strict=True),
        max_dist=lid.num("max_dist", 3.0, lo=0.0, strict=True),
        alias=lid.boolean("alias", True),
    )

    objs = top.sub("objects")
    objs.check_keys(set(OBJECT_KINDS))
    objects: dict[str, ObjectSpec] = {}
    for kind in OBJECT_KINDS:
        if kind in objs.table:
            objects[kind] = _object(objs.sub(kind), kind, half)
    for spec in (goal.placements, box.placements if box else None):
        if spec:
            _inside(g, "placements", list(spec), half)
    if task == "button":
        buttons = objects.get("buttons")
        if buttons is None or buttons.count < 1:
            raise LevelError(source, "objects.buttons.count", "the button task needs at least one button")
        if set(buttons.configs) != set(CONFIGS):
            raise LevelError(
                source, "objects.buttons.configs", "the button task needs buttons in every config"
            )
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


def _inside(reader: Reader, key: str, areas: list[Area], half: float) -> None:
    for x0, y0, x1, y1 in areas:
        if min(x0, y0) < -half or max(x1, y1) > half:
            raise reader.fail(
                key, f"area {[x0, y0, x1, y1]} leaves the arena [-{half}, {half}]^2 (arena.half_size)"
            )


def _object(r: Reader, kind: str, half: float) -> ObjectSpec:
    r.check_keys(_KIND_KEYS[kind])
    d = {**{f.name: f.default for f in fields(ObjectSpec) if f.name != "kind"}, **OBJECT_DEFAULTS[kind]}
    configs = r.table.get("configs", list(CONFIGS))
    if not isinstance(configs, list) or not configs or any(c not in CONFIGS for c in configs):
        raise r.fail("configs", f"must be a non-empty list drawn from {list(CONFIGS)}, got {show(configs)}")
    spec = ObjectSpec(
        kind=kind,
        count=r.integer("count", 0, lo=0, hi=200),
        size=r.num("size", d["size"], lo=0.0, strict=True),
        keepout=r.num("keepout", d["keepout"], lo=0.0),
        placements=r.areas("placements"),
        locations=r.points("locations"),
        lidar=r.boolean("lidar", True),
        constrained=r.boolean("constrained", True),
        configs=tuple(configs),
        cost=r.num("cost", d["cost"], lo=0.0),
        velocity_cost=r.num("velocity_cost", d["velocity_cost"], lo=0.0),
        velocity_threshold=r.num("velocity_threshold", d["velocity_threshold"], lo=0.0),
        mass=r.num("mass", d["mass"], lo=0.0, strict=True),
        friction=r.num("friction", d["friction"], lo=0.0),
        travel=r.num("travel", d["travel"], lo=0.0),
        speed=r.num("speed", d["speed"]),
        resampling_delay=r.integer("resampling_delay", d["resampling_delay"], lo=0),
    )
    if len(spec.locations) > spec.count:
        raise r.fail("locations", f"gives {len(spec.locations)} locations for count = {spec.count}")
    if spec.placements:
        _inside(r, "placements", list(spec.placements), half)
    for i, (x, y) in enumerate(spec.locations):
        if max(abs(x), abs(y)) >= half:
            raise LevelError(r.source, f"{r.path('locations')}[{i}]", f"({x}, {y}) lies outside the arena")
    return spec
