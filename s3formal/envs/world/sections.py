"""The sections of a level file: the goal, box, lidar, robot and object-set tables, each read and checked.

:func:`s3formal.envs.world.level.parse_level` reads the top level and the sections through these readers;
every mistake raises :class:`~s3formal.envs.world.schema.LevelError` naming the file and the dotted field.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from s3formal.envs.world.robots import ROBOT_PARAMS
from s3formal.envs.world.schema import Area, LevelError, Point2, Reader, show

__all__ = [
    "CONFIGS",
    "OBJECT_DEFAULTS",
    "OBJECT_KINDS",
    "TASKS",
    "BoxSpec",
    "GoalSpec",
    "LidarSpec",
    "ObjectSpec",
    "RewardSpec",
    "box_section",
    "goal_section",
    "inside",
    "lidar_section",
    "objects_section",
    "robot_section",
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


def robot_section(top: Reader) -> tuple[str, float, Point2 | None, float | None, dict[str, dict[str, float]]]:
    """``[robot]``: the name, keepout, location, heading and the per-robot parameter overrides."""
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
    return robot, robot_keepout, robot_location, heading, robot_params


def goal_section(top: Reader) -> GoalSpec:
    g = top.sub("goal")
    g.check_keys({"size", "keepout", "location", "relocate", "placements"})
    goal = GoalSpec(
        size=g.num("size", 0.3, lo=0.0, strict=True),
        keepout=g.num("keepout", 0.305, lo=0.0),
        location=g.point("location"),
        relocate=g.boolean("relocate", True),
        placements=g.areas("placements"),
    )
    return goal


def box_section(top: Reader, task: str) -> BoxSpec | None:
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
    return box


def lidar_section(top: Reader) -> LidarSpec:
    lid = top.sub("lidar")
    lid.check_keys({f.name for f in fields(LidarSpec)})
    lidar = LidarSpec(
        num_bins=lid.integer("num_bins", 16, lo=1, hi=1024),
        mode=lid.choice("mode", "exp", ("exp", "linear")),
        exp_gain=lid.num("exp_gain", 1.0, lo=0.0, strict=True),
        max_dist=lid.num("max_dist", 3.0, lo=0.0, strict=True),
        alias=lid.boolean("alias", True),
    )
    return lidar


def objects_section(
    top: Reader, half: float, task: str, goal: GoalSpec, box: BoxSpec | None
) -> dict[str, ObjectSpec]:
    """``[objects]``, checked against the task; the goal and box placements checked inside the arena."""
    source, g = top.source, top.sub("goal")
    objs = top.sub("objects")
    objs.check_keys(set(OBJECT_KINDS))
    objects: dict[str, ObjectSpec] = {}
    for kind in OBJECT_KINDS:
        if kind in objs.table:
            objects[kind] = _object(objs.sub(kind), kind, half)
    for spec in (goal.placements, box.placements if box else None):
        if spec:
            inside(g, "placements", list(spec), half)
    if task == "button":
        buttons = objects.get("buttons")
        if buttons is None or buttons.count < 1:
            raise LevelError(source, "objects.buttons.count", "the button task needs at least one button")
        if set(buttons.configs) != set(CONFIGS):
            raise LevelError(
                source, "objects.buttons.configs", "the button task needs buttons in every config"
            )
    return objects


def inside(reader: Reader, key: str, areas: list[Area], half: float) -> None:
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
        inside(r, "placements", list(spec.placements), half)
    for i, (x, y) in enumerate(spec.locations):
        if max(abs(x), abs(y)) >= half:
            raise LevelError(r.source, f"{r.path('locations')}[{i}]", f"({x}, {y}) lies outside the arena")
    return spec
