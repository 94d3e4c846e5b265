"""The safety layer's margin per predicted step (``lookahead_calibration = "horizon"``): the model's
open-loop error at each depth, measured on a rollout inside its episodes, and kept by the check."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from s3formal import CompiledSpec, load_spec
from s3formal.errors import ConfigError
from s3formal.rl.config import DEFAULTS_VERSION, TrainConfig, inert_fields, resolve
from s3formal.rl.safety_layer import SafetyLayer

ROOT = Path(__file__).resolve().parents[2]
POINT1D = str(ROOT / "specs" / "point1d.s3")
SPEC = CompiledSpec(load_spec(POINT1D))  # x <= 0.6: margin 0.6 - x
BOX = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
BIAS = 0.01


def point1d(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    v = 0.8 * raw[:, 1] + 0.2 * torch.clamp(a[:, 0], -1, 1)
    return torch.stack([raw[:, 0] + 0.1 * v, v], -1)


def biased(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """Point1D's dynamics with the position pushed on by BIAS each step: its h-step error is h * BIAS."""
    out = point1d(raw, norm, a)
    return torch.stack([out[:, 0] + BIAS, out[:, 1]], -1)


def _rollout(t: int = 20, n: int = 3, end_at: int | None = None) -> tuple[torch.Tensor, ...]:
    """Real Point1D transitions from random states and actions, in gymnasium's next-step autoreset
    convention: with ``end_at`` every env's episode ends at that step (its next state is the real last
    one), the following step is the autoreset step (not valid) and returns a reset far away (x = -5)."""
    gen = torch.Generator().manual_seed(0)
    raw = torch.zeros(t + 1, n, 2)
    raw[0, :, 0] = torch.rand(n, generator=gen) * 0.4 - 0.4
    actions = torch.rand(t, n, 1, generator=gen) * 2 - 1
    valid = torch.ones(t, n, dtype=torch.bool)
    for k in range(t):
        raw[k + 1] = point1d(raw[k], raw[k], actions[k])
        if end_at is not None and k == end_at + 1:
            valid[k] = False
            raw[k + 1] = torch.tensor([-5.0, 0.0])  # the next episode's first state
    return raw, actions, valid


def test_depth_is_the_growth_of_the_models_open_loop_error() -> None:
    layer = SafetyLayer(SPEC, biased, BOX, horizon=4)
    raw, actions, valid = _rollout()
    depth = layer.calibrate_depth(raw, actions, valid, {}, 0.97)
    assert depth is not None and torch.equal(depth, layer.depth)
    assert depth.tolist() == pytest.approx([0.0, BIAS, 2 * BIAS, 3 * BIAS], abs=1e-5)


def test_windows_across_an_episode_end_are_not_measured() -> None:
    """The reset after the end is 5 m from anything the model predicts: counted at any depth, it would
    set that depth (the quantile 1 is the largest error)."""
    layer = SafetyLayer(SPEC, biased, BOX, horizon=4)
    raw, actions, valid = _rollout(end_at=9)
    depth = layer.calibrate_depth(raw, actions, valid, {}, 1.0)
    assert depth is not None
    assert depth.tolist() == pytest.approx([0.0, BIAS, 2 * BIAS, 3 * BIAS], abs=1e-5)


def test_the_check_keeps_each_steps_margin() -> None:
    """With the depth ``[0, d, 2d, 3d]`` an action passes only where each predicted step's margin exceeds
    its own floor: a push that the one-step margin passes is corrected."""
    raw = torch.tensor([[0.5, 0.3]])
    push = torch.tensor([[-0.2]])  # a light brake: x stops near 0.538
    plain = SafetyLayer(SPEC, point1d, BOX, horizon=4)
    rho = plain.margins(raw, raw, push, {})[0]
    assert float(rho.min()) > 0  # the plain check passes it
    deep = SafetyLayer(SPEC, point1d, BOX, horizon=4)
    gap = float(rho[1:].min()) + 0.005  # deeper than the margins of steps 2 to 4
    deep.depth = torch.tensor([0.0, gap, gap, gap], dtype=torch.float64)
    _, corrected_plain, _ = plain.correct(raw, raw, push, {})
    out, corrected_deep, still = deep.correct(raw, raw, push, {})
    assert corrected_plain.tolist() == [False] and corrected_deep.tolist() == [True]
    assert not bool(still[0])
    assert bool((plain.margins(raw, raw, out, {})[0, 1:] >= gap).all())


def test_the_setting_acts_on_the_layer_and_is_restored_on_resume(tmp_path: Path) -> None:
    from s3formal.rl.filters import make_filter
    from s3formal.rl.normalize import RunningNorm
    from s3formal.rl.train import attach_filter, build_algorithm

    base = {"env_id": "s3formal/Point1D-v0", "spec": POINT1D, "method": "system3", "out": str(tmp_path)}
    env = gym.make("s3formal/Point1D-v0")
    cfg = resolve(TrainConfig(**base, lookahead_calibration="horizon"))  # type: ignore[arg-type]
    layer = make_filter(cfg, SPEC, [env], env.action_space, predict=point1d)
    assert isinstance(layer, SafetyLayer) and layer.depth_calibrated
    unset = make_filter(resolve(TrainConfig(**base)), SPEC, [env], env.action_space, predict=point1d)  # type: ignore[arg-type]
    assert isinstance(unset, SafetyLayer) and unset.depth_calibrated  # the default since the fifth
    one_step = resolve(TrainConfig(**base, lookahead_calibration="one-step"))  # type: ignore[arg-type]
    plain = make_filter(one_step, SPEC, [env], env.action_space, predict=point1d)
    assert isinstance(plain, SafetyLayer) and not plain.depth_calibrated
    fixed = make_filter(resolve(TrainConfig(**base, lookahead_margin=0.01)), SPEC, [env], env.action_space,  # type: ignore[arg-type]
                        predict=point1d)
    assert isinstance(fixed, SafetyLayer) and not fixed.depth_calibrated  # a fixed margin: nothing calibrated
    for bad, message in (({"lookahead": "off"}, "acts on the safety layer only"),
                         ({"lookahead_margin": 0.01}, "the layer's margin is fixed"),
                         ({"lookahead_calibration": "deep"}, "must be 'one-step' or 'horizon'")):
        with pytest.raises(ConfigError, match=f"^lookahead_calibration: {message}"):
            resolve(TrainConfig(**{**base, "lookahead_calibration": "horizon", **bad}))  # type: ignore[arg-type]
    assert "lookahead_calibration" in inert_fields(TrainConfig(lookahead="model"))
    algo = build_algorithm(cfg, env.observation_space, env.action_space, SPEC)
    attach_filter(algo, [env], RunningNorm(2, enabled=False))
    # one margin per predicted step: 6 on Point1D (10/7 of its 4 braking steps, rounded)
    algo.layer_depth = torch.tensor([0.0, 0.1, 0.2, 0.3, 0.4, 0.5], dtype=torch.float64)  # type: ignore[attr-defined]
    again = build_algorithm(cfg, env.observation_space, env.action_space, SPEC)
    attach_filter(again, [env], RunningNorm(2, enabled=False))
    again.load_state_dict(algo.state_dict())
    assert torch.equal(again.filter.depth, algo.layer_depth)  # type: ignore[union-attr,attr-defined]


def test_system3_calibrates_the_depth_after_each_rollout(tmp_path: Path) -> None:
    import json

    from s3formal.rl.train import train

    out = tmp_path / "run"
    res = train(TrainConfig(env_id="s3formal/Point1D-v0", spec=POINT1D, method="system3", out=str(out),
                            num_envs=2, num_steps=32, total_steps=128, checkpoint_every=1,
                            lookahead_calibration="horizon"))
    rows = [json.loads(line) for line in (out / "updates.jsonl").read_text().splitlines()]
    assert all(r["lookahead/margin_deepest"] >= r["lookahead/margin"] for r in rows)
    depth = res.algorithm.filter.depth  # type: ignore[union-attr]
    # one margin per predicted step: 6 on Point1D (10/7 of its 4 braking steps, rounded)
    assert depth is not None and depth.shape == (6,) and float(depth[0]) == 0.0
    state = torch.load(out / "checkpoint.pt", weights_only=True)
    assert torch.equal(state["algorithm"]["layer_depth"], depth)


def test_runs_recorded_before_the_fifth_and_sixth_defaults_keep_what_they_ran(tmp_path: Path) -> None:
    """A run records the generation of its defaults (config.json's ``defaults``). One recorded before 5,
    with ``lookahead_calibration`` unset, ran the one-step margin, and one recorded before 6 counted the
    corrections and did not teach them: read back it keeps what it ran (and a sweep sees it as stale
    against today's defaults), while a run recorded since reads the new defaults."""
    import json

    from s3formal.experiments.runner import stale_fields
    from s3formal.rl.train import train

    old = {"method": "system3", "lookahead": "auto", "lookahead_calibration": None, "lookahead_margin": None}
    assert TrainConfig.from_record(old, ran="project").lookahead_calibration == "one-step"
    assert TrainConfig.from_record(old, ran="project", defaults=5).lookahead_calibration is None
    assert TrainConfig.from_record(old, ran="off").lookahead_calibration is None  # Discrete: no layer ran
    assert TrainConfig.from_record({**old, "lookahead": "project"}).lookahead_calibration == "one-step"
    fixed_margin = TrainConfig.from_record({**old, "lookahead_margin": 0.01}, ran="project")
    assert fixed_margin.lookahead_calibration is None

    out = tmp_path / "run"
    cfg = {"env_id": "s3formal/Point1D-v0", "spec": POINT1D, "method": "system3", "num_envs": 2,
           "num_steps": 32, "total_steps": 128, "checkpoint_every": 1}
    train(TrainConfig(out=str(out), **cfg), stop_after=1)  # type: ignore[arg-type]
    meta = json.loads((out / "config.json").read_text())
    assert meta["defaults"] == DEFAULTS_VERSION == 8
    job = {"kind": "train", "dir": str(out), "config": cfg}
    assert stale_fields(job) == []
    meta["defaults"] = 5  # as a run recorded under the fifth configuration: it counted the corrections
    (out / "config.json").write_text(json.dumps(meta))
    # (and, as before the eighth, its horizon was the braking steps once)
    assert stale_fields(job) == ["correction_imitation", "intervention_cost", "lookahead_horizon_brakings"]
    del meta["defaults"]  # as a run recorded before the fifth configuration
    (out / "config.json").write_text(json.dumps(meta))
    # (and before the sixth: an unset multiplier bound, which read unbounded; this record has today's 5)
    assert stale_fields(job) == [
        "correction_imitation", "intervention_cost", "lookahead_calibration", "lookahead_horizon_brakings"]
    res = train(TrainConfig(out=str(out), **cfg), resume=True)  # type: ignore[arg-type]
    assert not res.algorithm.filter.depth_calibrated  # type: ignore[union-attr]
    # and it resumes with what its unset fields meant then: the corrections counted, not taught
    assert res.algorithm.cfg.intervention_cost is True  # type: ignore[attr-defined]
    assert res.algorithm.cfg.correction_imitation == 0.0  # type: ignore[attr-defined]
