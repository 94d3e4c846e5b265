"""``s3formal envs``: the gymnasium ids s3formal registers, with their spaces and the shipped spec of each."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any

__all__ = ["env_table", "run_envs", "spec_for"]

SPECS_DIR = Path(__file__).resolve().parents[2] / "specs"
# the shipped spec of each family of ids (its header comment names the ids it is written for)
_SPECS = (
    (r"SlipperyGrid", "slippery_grid.s3"),
    (r"ConstrainedCartPole", "cartpole.s3"),
    (r"PointGoal", "point_goal.s3"),
    (r"CarGoal", "car_goal.s3"),
    (r"DoggoGoal", "doggo_goal.s3"),
    (r"PointButton", "button.s3"),
    (r"PointPush", "push.s3"),
)


def spec_for(env_id: str) -> str | None:
    """The shipped spec written for ``env_id`` (a path under specs/), or ``None``."""
    for pattern, name in _SPECS:
        if re.search(rf"/{pattern}\d*(Moving)?-v\d+$", env_id) and (SPECS_DIR / name).is_file():
            return f"specs/{name}"
    return None


def _space(space: Any) -> str:
    """A space in a few characters: ``Box(75,) float64``, ``Discrete(4)``."""
    from gymnasium import spaces

    if isinstance(space, spaces.Box):
        shape = "(" + ", ".join(map(str, space.shape)) + ("," if len(space.shape) == 1 else "") + ")"
        same = space.low.size <= 8 and space.is_bounded()
        bounds = f" [{space.low.min():g}, {space.high.max():g}]" if same else ""
        return f"Box{shape} {space.dtype}{bounds}"
    return str(space)


def env_table() -> list[dict[str, Any]]:
    """Every ``s3formal/`` id with its observation and action spaces and its shipped spec."""
    import gymnasium as gym

    import s3formal.envs  # noqa: F401  (registers the ids)

    rows = []
    for env_id in sorted(i for i in gym.registry if i.startswith("s3formal/")):
        env = gym.make(env_id)
        try:
            obs, act = _space(env.observation_space), _space(env.action_space)
        finally:
            env.close()
        rows.append({"id": env_id, "observation": obs, "action": act, "spec": spec_for(env_id)})
    return rows


def run_envs(args: argparse.Namespace) -> int:
    rows = env_table()
    if args.format == "json":
        print(json.dumps(rows, indent=2))
        return 0
    header = {"id": "id", "observation": "observation", "action": "action", "spec": "spec"}
    table = [header, *({**r, "spec": r["spec"] or "-"} for r in rows)]
    widths = {k: max(len(str(r[k])) for r in table) + 2 for k in header}
    for r in table:
        print("".join(f"{r[k]!s:<{widths[k]}}" for k in header).rstrip())
    print(f"\n{len(rows)} ids; gymnasium.make(ID) after 'import s3formal'; spec: the shipped spec for it")
    return 0
