"""The sixth recommended configuration: System III's recommended preset bounds the adaptive objective's
multiplier at 5 (``lagrangian_upper_bound``), so that the task keeps at least a sixth of the advantage;
runs recorded before it (config.json's ``defaults`` below 6) stay unbounded."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import pytest

from s3formal import CompiledSpec, load_spec
from s3formal.errors import ConfigError
from s3formal.rl.config import DEFAULTS_VERSION, PRESETS, TrainConfig, resolve
from s3formal.rl.train import build_algorithm, train

ROOT = Path(__file__).resolve().parents[2]
POINT1D = str(ROOT / "specs" / "point1d.s3")
BASE = {"env_id": "s3formal/Point1D-v0", "spec": POINT1D}


def _bound(**kw: object) -> float | None:
    return resolve(TrainConfig(**{**BASE, **kw})).lagrangian_upper_bound  # type: ignore[arg-type]


def test_the_recommended_preset_bounds_system3s_multiplier_at_five() -> None:
    assert PRESETS["recommended"]["lagrangian_upper_bound"] == 5.0
    assert _bound(method="system3") == 5.0
    assert _bound(method="system3", lagrange="pid") == 5.0  # in place of the PID multiplier's own 100
    # the Lagrangian baselines keep OmniSafe's unbounded multiplier; the fixed objective has none
    assert _bound(method="ppo-lag") is None and _bound(method="trpo-lag") is None
    assert _bound(method="system3", preset="paper") is None
    assert _bound(method="system3", constraint_objective="fixed", constraint_shift=1.0) is None
    assert _bound(method="system3", preset="paper", constraint_objective="adaptive") is None
    # set, it is kept; inf (a TOML float, or the string --set passes) is unbounded
    assert _bound(method="system3", lagrangian_upper_bound=2) == 2.0
    assert _bound(method="system3", lagrangian_upper_bound=math.inf) == math.inf
    assert _bound(method="system3", lagrangian_upper_bound="inf") == math.inf
    assert _bound(method="ppo-lag", lagrangian_upper_bound="Infinity") == math.inf
    for bad in (0, -1.0, "x", math.nan, True):
        with pytest.raises(ConfigError, match="^lagrangian_upper_bound: must be a number > 0 or inf"):
            _bound(method="system3", lagrangian_upper_bound=bad)


def test_the_default_bound_holds_the_multiplier_and_inf_lets_it_grow(tmp_path: Path) -> None:
    """Every rollout fully violating: the default multiplier stops at 5, the unbounded one goes past it."""
    env = gym.make("s3formal/Point1D-v0")
    spec = CompiledSpec(load_spec(POINT1D))
    values = {}
    for name, kw in (("default", {}), ("inf", {"lagrangian_upper_bound": math.inf})):
        cfg = resolve(TrainConfig(method="system3", out=str(tmp_path / name), **BASE, **kw))  # type: ignore[arg-type]
        algo = build_algorithm(cfg, env.observation_space, env.action_space, spec)
        for _ in range(120):  # Adam at lr 0.1 moves it by about 0.1 per update
            value = algo.multiplier.update(1.0)  # type: ignore[attr-defined]
        values[name] = value
    assert values["default"] == pytest.approx(5.0)
    assert values["inf"] > 8.0


def test_runs_recorded_before_the_sixth_defaults_stay_unbounded(tmp_path: Path) -> None:
    """A recorded run left unset read unbounded before 6 (the PID multiplier: its own 100): read back it
    keeps that (a sweep sees it as stale against today's default, and a resumed run stays unbounded); where
    no preset bound applies (the paper preset, the fixed objective, another method) nothing changes."""
    from s3formal.experiments.runner import stale_fields

    old = {"method": "system3", "preset": "recommended", "constraint_objective": "adaptive",
           "lagrange": "adam", "lagrangian_upper_bound": None}
    assert TrainConfig.from_record(old).lagrangian_upper_bound == math.inf
    assert TrainConfig.from_record(old, defaults=5).lagrangian_upper_bound == math.inf
    assert TrainConfig.from_record({**old, "lagrange": "pid"}, defaults=5).lagrangian_upper_bound == 100.0
    assert TrainConfig.from_record(old, defaults=6).lagrangian_upper_bound is None
    assert TrainConfig.from_record({**old, "lagrangian_upper_bound": 3.0}).lagrangian_upper_bound == 3.0
    for other in ({"preset": "paper"}, {"constraint_objective": "fixed"}, {"method": "ppo-lag"}):
        assert TrainConfig.from_record({**old, **other}, defaults=5).lagrangian_upper_bound is None

    out = tmp_path / "run"
    # the sixth's corrections (counted, not taught) and horizon (the braking steps once), named: the seventh
    # and eighth defaults changed them
    cfg = {**BASE, "method": "system3", "num_envs": 2, "num_steps": 32, "total_steps": 128,
           "checkpoint_every": 1, "intervention_cost": True, "correction_imitation": 0.0,
           "lookahead_horizon_brakings": 1.0}
    train(TrainConfig(out=str(out), **cfg), stop_after=1)  # type: ignore[arg-type]
    meta = json.loads((out / "config.json").read_text())
    assert meta["defaults"] == DEFAULTS_VERSION >= 6
    assert meta["config"]["lagrangian_upper_bound"] == 5.0
    job = {"kind": "train", "dir": str(out), "config": cfg}
    assert stale_fields(job) == []
    meta["defaults"] = 5
    meta["config"]["lagrangian_upper_bound"] = None  # as the fifth configuration recorded it
    (out / "config.json").write_text(json.dumps(meta))
    assert stale_fields(job) == ["lagrangian_upper_bound"]
    res = train(TrainConfig(out=str(out), **cfg), resume=True)  # type: ignore[arg-type]
    assert res.algorithm.multiplier.upper_bound == math.inf  # type: ignore[attr-defined]
    # the experiment that ran it names the unbounded multiplier, and is not stale
    assert stale_fields({**job, "config": {**cfg, "lagrangian_upper_bound": math.inf}}) == []


def test_an_unbounded_multiplier_is_recorded_as_standard_json(tmp_path: Path) -> None:
    """config.json writes ``inf`` as the string ``"inf"`` (never the bare token ``Infinity``, which other
    JSON readers refuse), and reads it back as unbounded: not stale, and resumed unbounded."""
    from s3formal.experiments.runner import stale_fields

    out = tmp_path / "run"
    cfg = {**BASE, "method": "system3", "num_envs": 2, "num_steps": 32, "total_steps": 128,
           "checkpoint_every": 1, "lagrangian_upper_bound": math.inf}
    train(TrainConfig(out=str(out), **cfg), stop_after=1)  # type: ignore[arg-type]
    text = (out / "config.json").read_text()
    assert "Infinity" not in text

    def refuse(token: str) -> None:
        raise AssertionError(f"non-standard JSON token {token}")

    meta = json.loads(text, parse_constant=refuse)
    assert meta["config"]["lagrangian_upper_bound"] == "inf"
    assert stale_fields({"kind": "train", "dir": str(out), "config": cfg}) == []
    res = train(TrainConfig(out=str(out), **cfg), resume=True)  # type: ignore[arg-type]
    assert res.algorithm.multiplier.upper_bound == math.inf  # type: ignore[attr-defined]
