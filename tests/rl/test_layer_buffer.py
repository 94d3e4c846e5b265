"""The safety layer's buffer (``lookahead_buffer``): room kept beyond the calibrated margin, fixed or
measured as one real step's change of the spec's margin."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from s3formal import CompiledSpec, load_spec
from s3formal.errors import ConfigError
from s3formal.rl.config import TrainConfig, resolve
from s3formal.rl.safety_layer import SafetyLayer

ROOT = Path(__file__).resolve().parents[2]
POINT1D = str(ROOT / "specs" / "point1d.s3")
SPEC = CompiledSpec(load_spec(POINT1D))  # x <= 0.6: margin 0.6 - x
BOX = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)


def point1d(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    v = 0.8 * raw[:, 1] + 0.2 * torch.clamp(a[:, 0], -1, 1)
    return torch.stack([raw[:, 0] + 0.1 * v, v], -1)


def _transitions(n: int = 200) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``n`` transitions with known steps ``|x' - x|`` (0 .. 0.0199, alternating in sign) and model errors
    ``|x^ - x'|`` (0 .. 0.00995); the margin's changes are the steps, its errors the model's."""
    now = torch.zeros(n, 2)
    now[:, 0] = torch.linspace(-0.5, 0.4, n)
    step = torch.arange(n, dtype=torch.float32) * 1e-4
    sign = torch.where(torch.arange(n) % 2 == 0, 1.0, -1.0)
    real = now.clone()
    real[:, 0] += sign * step
    err = torch.arange(n, dtype=torch.float32) * 5e-5
    pred = real.clone()
    pred[:, 0] -= sign * err
    return now, real, pred, step


def test_step_buffer_is_the_quantile_of_one_steps_change_of_the_margin() -> None:
    layer = SafetyLayer(SPEC, point1d, BOX, horizon=1, eps=1e-3)
    layer.set_buffer("step")
    assert layer.buffer == 0.0 and layer.floor == 0.0  # nothing measured before the first rollout
    now, real, pred, step = _transitions()
    valid = torch.ones(200, dtype=torch.bool)
    eps = layer.calibrate(pred, real, {}, valid, 0.9, current=now)
    b = float(torch.quantile(step.double(), 0.9))
    q = float(torch.quantile((torch.arange(200) * 5e-5).double(), 0.9))
    assert layer.buffer == pytest.approx(b, rel=1e-3)
    assert eps == pytest.approx(1e-3 + q + b, rel=1e-3) and layer.floor == pytest.approx(q + b, rel=1e-3)
    valid[100:] = False  # the large steps drop out, as the large errors do
    layer.calibrate(pred, real, {}, valid, 0.9, current=now)
    assert layer.buffer == pytest.approx(float(torch.quantile(step[:100].double(), 0.9)), rel=1e-3)
    with pytest.raises(ValueError, match="needs the rollout's current states"):
        layer.calibrate(pred, real, {}, valid, 0.9)


def test_fixed_buffer_acts_from_the_start_and_corrections_keep_it() -> None:
    """x' = x + 0.08 v + 0.02 a: with a buffer of 0.05 a proposal predicted 0.03 inside the safe set is
    corrected to 0.05 + 1e-3 inside it; without the buffer it passes unchanged."""
    s0 = torch.tensor([[0.55, 0.0]])
    a = torch.tensor([[1.0]])  # x' = 0.57: margin 0.03
    plain = SafetyLayer(SPEC, point1d, BOX, horizon=1, eps=1e-3)
    out, corrected, _ = plain.correct(s0, s0, a, {})
    assert not bool(corrected.any()) and torch.equal(out, a)
    layer = SafetyLayer(SPEC, point1d, BOX, horizon=1, eps=1e-3)
    layer.set_buffer(0.05)
    assert layer.floor == pytest.approx(0.05) and layer.eps == pytest.approx(0.051)
    out, corrected, still = layer.correct(s0, s0, a, {})
    assert bool(corrected.all()) and not bool(still.any())
    assert float(point1d(s0, s0, out)[0, 0]) == pytest.approx(0.6 - 0.051, abs=1e-4)
    now, real, pred, _ = _transitions()
    eps = layer.calibrate(pred, real, {}, torch.ones(200, dtype=torch.bool), 0.9)  # no current needed
    q = float(torch.quantile((torch.arange(200) * 5e-5).double(), 0.9))
    assert eps == pytest.approx(1e-3 + q + 0.05, rel=1e-3)


def test_buffer_settings_are_checked() -> None:
    base = {"env_id": "s3formal/Point1D-v0", "spec": POINT1D, "method": "system3"}
    assert resolve(TrainConfig(**base, lookahead_buffer=1)).lookahead_buffer == 1.0  # type: ignore[arg-type]
    assert resolve(TrainConfig(**base, lookahead_buffer="step")).lookahead_buffer == "step"  # type: ignore[arg-type]
    for bad, message in (
        ({"lookahead_buffer": -0.1}, "must be 'step' or a number >= 0, got -0.1"),
        ({"lookahead_buffer": "steps"}, "must be 'step' or a number >= 0, got 'steps'"),
        ({"lookahead_buffer": True}, "must be 'step' or a number >= 0, got True"),
        ({"lookahead_buffer": float("inf")}, "must be 'step' or a number >= 0, got inf"),
        ({"lookahead_buffer": 0.01, "lookahead": "off"}, "acts on the safety layer only"),
        ({"lookahead_buffer": 0.01, "lookahead_margin": 0.02}, "the layer's margin is fixed by"),
    ):
        with pytest.raises(ConfigError, match=f"^lookahead_buffer: {message}"):
            resolve(TrainConfig(**{**base, **bad}))  # type: ignore[arg-type]


def test_discrete_actions_refuse_a_buffer_that_would_not_act(tmp_path: Path) -> None:
    from s3formal.rl.train import train

    cfg = TrainConfig(env_id="s3formal/CostlyBandit-v0", spec=str(ROOT / "specs" / "bandit.s3"),
                      method="system3", out=str(tmp_path / "b"), lookahead_buffer="step", total_steps=64)
    with pytest.raises(ConfigError, match="^lookahead_buffer: lookahead = 'auto' runs no filter"):
        train(cfg)


def test_system3_measures_the_step_buffer_each_rollout(tmp_path: Path) -> None:
    from s3formal.rl.train import train

    out = tmp_path / "run"
    res = train(TrainConfig(env_id="s3formal/Point1D-v0", spec=POINT1D, method="system3", out=str(out),
                            num_envs=2, num_steps=32, total_steps=128, checkpoint_every=1,
                            lookahead_buffer="step"))
    rows = [json.loads(line) for line in (out / "updates.jsonl").read_text().splitlines()]
    assert len(rows) == 2 and all(r["lookahead/buffer"] > 0 for r in rows)
    assert all(r["lookahead/margin"] >= r["lookahead/buffer"] + 1e-3 for r in rows)
    layer = res.algorithm.filter
    assert isinstance(layer, SafetyLayer) and layer.buffer == rows[-1]["lookahead/buffer"]
    plain = tmp_path / "plain"
    train(TrainConfig(env_id="s3formal/Point1D-v0", spec=POINT1D, method="system3", out=str(plain),
                      num_envs=2, num_steps=32, total_steps=64))
    first = json.loads((plain / "updates.jsonl").read_text().splitlines()[0])
    assert "lookahead/buffer" not in first  # no buffer: not logged
