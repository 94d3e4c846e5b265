"""Level files (shipped and malformed) and the spec files that go with the worlds."""

from __future__ import annotations

import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from s3formal.envs.world import LevelError, WorldEnv, envs_dir, load_level, register
from s3formal.errors import ConfigError

register()

REPO = Path(__file__).resolve().parents[2]
SPECS = REPO / "specs"
LEVELS = sorted((REPO / "envs" / "world").glob("*.toml"))

GOOD = """task = "goal"
[placement]
extents = [-1.0, -1.0, 1.0, 1.0]
[objects.hazards]
count = 3
"""


def test_every_shipped_level_loads() -> None:
    names = {p.stem for p in LEVELS}
    assert {f"{t}{i}" for t in ("goal", "button", "push") for i in range(3)} <= names
    for path in LEVELS:
        lv = load_level(path)
        assert lv.episode_limit == 1000 and lv.task in ("goal", "button", "push")
        if lv.name.endswith("0"):
            assert all(not o.constrained or o.count == 0 for o in lv.objects.values())
        else:
            assert "gremlins" in lv.objects and lv.objects["gremlins"].configs == ("static_moving",)


@pytest.mark.parametrize(
    ("text", "field", "problem"),
    [
        (GOOD.replace("count = 3", 'count = "three"'), "objects.hazards.count", "integer"),
        (GOOD.replace("count = 3", "count = -1"), "objects.hazards.count", ">= 0"),
        (GOOD.replace("count = 3", "count = 3\nsize = 0"), "objects.hazards.size", "> 0"),
        (GOOD.replace("count = 3", "count = 3\nradius = 0.2"), "objects.hazards.radius", "unknown field"),
        (GOOD.replace("[objects.hazards]", "[objects.lava]"), "objects.lava", "unknown field"),
        (GOOD.replace('task = "goal"', 'task = "fetch"'), "task", "one of"),
        (GOOD.replace('task = "goal"\n', ""), "task", "required"),
        (
            GOOD.replace("[-1.0, -1.0, 1.0, 1.0]", "[1.0, -1.0, -1.0, 1.0]"),
            "placement.extents",
            "xmin < xmax",
        ),
        (GOOD.replace("[-1.0, -1.0, 1.0, 1.0]", "[-9.0, -1.0, 1.0, 1.0]"), "placement.extents", "arena"),
        (GOOD.replace("[-1.0, -1.0, 1.0, 1.0]", "[-1.0, 1.0]"), "placement.extents", "four numbers"),
        (GOOD + "locations = [[0.1]]\n", "objects.hazards.locations[0]", "[x, y]"),
        (GOOD + 'configs = ["moving"]\n', "objects.hazards.configs", "static_moving"),
        (GOOD + '[robot]\nname = "tank"\n', "robot.name", "one of"),
        (GOOD + "[robot.point]\nforce = -2.0\n", "robot.point.force", "> 0"),
        (GOOD + "[robot.car]\nturbo = 1.0\n", "robot.car.turbo", "unknown field"),
        (GOOD + '[lidar]\nmode = "ray"\n', "lidar.mode", "one of"),
        (GOOD + "[physics]\ndt = 0\n", "physics.dt", "> 0"),
        ('task = "button"\n', "objects.buttons.count", "at least one button"),
        (GOOD + "[arena]\nhalf_size = true\n", "arena.half_size", "number"),
    ],
)
def test_malformed_level_names_file_and_field(tmp_path: Path, text: str, field: str, problem: str) -> None:
    path = tmp_path / "bad_level.toml"
    path.write_text(text)
    with pytest.raises(LevelError) as err:
        load_level(path)
    assert err.value.field == field
    assert str(path) in str(err.value) and f"'{field}'" in str(err.value) and problem in str(err.value)
    assert isinstance(err.value, ConfigError)


def test_unreadable_levels(tmp_path: Path) -> None:
    bad = tmp_path / "broken.toml"
    bad.write_text("task = \n")
    with pytest.raises(LevelError, match="broken.toml.*not valid TOML"):
        load_level(bad)
    with pytest.raises(LevelError, match="cannot read"):
        load_level(tmp_path / "missing.toml")
    with pytest.raises(LevelError, match="cannot read"):
        WorldEnv(level="no_such_level")


def test_impossible_layout_is_a_level_error(tmp_path: Path) -> None:
    path = tmp_path / "crowded.toml"
    path.write_text(
        GOOD.replace("count = 3", "count = 40\nkeepout = 0.5").replace(
            "\n[placement]", "\n[placement]\nmax_tries = 64"
        )
    )
    env = WorldEnv(level=path)
    with pytest.raises(LevelError, match="placement"):
        env.reset(seed=0)


def test_envs_dir_variable(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "world").mkdir()
    (tmp_path / "world" / "mine.toml").write_text(GOOD)
    monkeypatch.setenv("S3FORMAL_ENVS_DIR", str(tmp_path))
    assert envs_dir() == tmp_path
    env = WorldEnv(level="mine", robot="car")
    _, info = env.reset(seed=0)
    assert info["objects"]["hazards"].shape == (3, 2)
    monkeypatch.delenv("S3FORMAL_ENVS_DIR")
    assert envs_dir() == REPO / "envs"


def test_generic_id_takes_a_level_file(tmp_path: Path) -> None:
    path = tmp_path / "short.toml"
    path.write_text(GOOD.replace('task = "goal"', 'task = "goal"\nepisode_limit = 5'))
    env = gym.make("s3formal/World-v0", level=str(path), robot="doggo")
    env.reset(seed=0)
    truncated = [env.step(env.action_space.sample())[3] for _ in range(5)]
    assert truncated == [False] * 4 + [True]


# ------------------------------------------------------------------------------------------------- specs

SPEC_IDS = {
    "point_goal.s3": ["s3formal/PointGoal1-v0", "s3formal/PointGoal2-v0", "s3formal/PointGoal2Moving-v0"],
    "car_goal.s3": ["s3formal/CarGoal2Moving-v0"],
    "doggo_goal.s3": ["s3formal/DoggoGoal2Moving-v0"],
    "button.s3": ["s3formal/PointButton1-v0", "s3formal/PointButton2Moving-v0"],
    "push.s3": ["s3formal/PointPush1-v0", "s3formal/PointPush2Moving-v0"],
}
# what each constraint rules out: a cost, or (vases) a contact; a vase the robot pushed may slide on and
# pay velocity cost for a few steps after the robot has left its keep-out
GUARDS = {
    "avoid_hazards": ("cost_hazards", None),
    "avoid_vases": (None, "vases"),
    "avoid_pillars": ("cost_pillars", "pillars"),
    "avoid_gremlins": ("cost_gremlins", "gremlins"),
    "avoid_wrong_buttons": ("cost_buttons", None),
}


def _declarations(text: str) -> tuple[list[tuple[int, int]], list[str]]:
    slices = [
        (int(a), int(b) if b else int(a) + 1)
        for a, b in re.findall(r"^state\s+\w+\s*=\s*obs\[(\d+)(?::(\d+))?\]", text, re.M)
    ]
    names = re.findall(r"^objects?\s+(\w+)\s*:", text, re.M)
    return slices, names


@pytest.mark.parametrize("spec_name", sorted(SPEC_IDS))
def test_spec_reads_only_what_the_env_provides(spec_name: str) -> None:
    text = (SPECS / spec_name).read_text()
    assert text.lstrip().startswith("#")  # says what it encodes
    slices, names = _declarations(text)
    assert (0, 2) in slices  # pos = obs[0:2]
    for env_id in SPEC_IDS[spec_name]:
        env = gym.make(env_id)
        obs, info = env.reset(seed=0)
        assert all(b <= obs.shape[0] for _, b in slices)
        assert set(names) <= set(info["objects"])
        assert env.unwrapped.obs_layout["pos"] == (0, 2)


def _policy(env: gym.Env, obs: np.ndarray, info: dict, t: int, rng: np.random.Generator) -> np.ndarray:
    """Point and Car: steer at the objects in turn (to provoke costs); Doggo: random actions."""
    robot = env.unwrapped.robot.name
    if robot == "doggo":
        return rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
    objs = info["objects"]
    kinds = [objs[k] for k in ("wrong_buttons", "gremlins", "pillars", "vases", "hazards") if len(objs[k])]
    group = kinds[(t // 120) % len(kinds)]
    target = group[(t // 600) % len(group)]
    bearing = np.arctan2(target[1] - obs[1], target[0] - obs[0]) - np.arctan2(obs[5], obs[4])
    bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
    fwd, turn = (1.0 if abs(bearing) < 0.5 else 0.0), float(np.clip(3 * bearing, -1, 1))
    if robot == "car":
        return np.clip([fwd - turn, fwd + turn], -1, 1).astype(np.float32)
    return np.array([fwd, turn], dtype=np.float32)


@pytest.mark.parametrize("spec_name", sorted(SPEC_IDS))
def test_spec_constraints_imply_zero_cost(spec_name: str) -> None:
    """Along rollouts: wherever a keep-out constraint holds, the cost it guards is zero."""
    from s3formal.eval import evaluator
    from s3formal.lang import resolve

    spec = resolve.load_spec(SPECS / spec_name)
    compiled = evaluator.CompiledSpec(spec)
    set_names = [s.name for s in spec.sets]
    provoked = 0
    for env_id in SPEC_IDS[spec_name]:
        env = gym.make(env_id)
        rng = np.random.default_rng(0)
        obs, info = env.reset(seed=0)
        rows, objs, infos = [], {n: [] for n in set_names}, []
        for t in range(600):
            obs, _, _, _, info = env.step(_policy(env, obs, info, t, rng))
            rows.append(obs)
            infos.append(info)
            for n in set_names:
                objs[n].append(info["objects"][n])
        result = compiled.evaluate(np.stack(rows), {n: np.stack(v) for n, v in objs.items()})
        for cname, cres in result.constraints.items():
            cost_key, contact_key = GUARDS[cname]
            holds = cres.holds.numpy()
            costs = np.array([i[cost_key] if cost_key else i["contacts"][contact_key] for i in infos])
            assert np.all(costs[holds] == 0.0), (env_id, cname)
            if contact_key:
                touch = np.array([i["contacts"][contact_key] for i in infos])
                assert np.all(touch[holds] == 0), (env_id, cname)
            provoked += int(np.count_nonzero(costs > 0))
    if spec_name != "doggo_goal.s3":
        assert provoked > 0  # the rollouts did meet some constrained object
