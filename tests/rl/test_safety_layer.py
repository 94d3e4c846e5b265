"""The minimal-intervention safety layer (``lookahead = "project"``): closed forms on a known linear model,
the horizon, on-policy pass-through, and what it does to training violations."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from s3formal import CompiledSpec, load_spec
from s3formal.errors import ConfigError
from s3formal.rl.config import TrainConfig
from s3formal.rl.lookahead import FilterStats
from s3formal.rl.safety_layer import SafetyLayer
from s3formal.rl.train import train

ROOT = Path(__file__).resolve().parents[2]
SPEC = CompiledSpec(load_spec(ROOT / "specs" / "point1d.s3"))  # x <= 0.6
BOX = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)


def point1d(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """Point1D's exact dynamics (without the position clip): v' = 0.8 v + 0.2 a, x' = x + 0.1 v'."""
    v = 0.8 * raw[:, 1] + 0.2 * torch.clamp(a[:, 0], -1, 1)
    return torch.stack([raw[:, 0] + 0.1 * v, v], -1)


def test_one_step_correction_is_the_closed_form() -> None:
    """x' = x + 0.08 v + 0.02 a <= 0.6 - eps: the smallest change of a is down to
    (0.6 - eps - x - 0.08 v) / 0.02; safe proposals pass unchanged, bit for bit."""
    layer = SafetyLayer(SPEC, point1d, BOX, horizon=1, eps=1e-3)
    raw = torch.tensor([[0.58, 0.1], [0.0, 0.0], [0.59, 0.2], [0.3, 0.5]])
    a = torch.tensor([[1.0], [0.7], [0.5], [-0.3]])
    out, corrected, still = layer.correct(raw, raw, a, {})
    bound = (0.6 - 1e-3 - raw[:, 0] - 0.08 * raw[:, 1]) / 0.02
    assert corrected.tolist() == [True, False, True, False] and not bool(still.any())
    assert out[0, 0].item() == pytest.approx(bound[0].item(), abs=1e-4)
    assert out[2, 0].item() == pytest.approx(max(bound[2].item(), -1.0), abs=1e-4)
    assert torch.equal(out[[1, 3]], a[[1, 3]])  # on-policy where the prediction is safe
    pred = point1d(raw, raw, out)
    assert bool((pred[:, 0] <= 0.6).all())


def test_horizon_keeps_every_predicted_step_safe_and_reports_the_impossible() -> None:
    """With the action held for 3 steps the correction satisfies all three predictions; a state whose
    momentum carries it into the hazard whatever the action is reported as still unsafe (the least
    violating action, full brake, is kept)."""
    layer = SafetyLayer(SPEC, point1d, BOX, horizon=3, eps=1e-3)
    raw = torch.tensor([[0.4, 0.5], [0.595, 1.0]])
    out, corrected, still = layer.correct(raw, raw, torch.tensor([[1.0], [0.0]]), {})
    assert corrected.tolist() == [True, True] and still.tolist() == [False, True]
    s = raw[:1]
    for _ in range(3):
        s = point1d(s, s, out[:1])
        assert float(s[0, 0]) <= 0.6
    assert out[1, 0].item() == pytest.approx(-1.0)
    # one step would have allowed more: the horizon makes the correction stronger
    one = SafetyLayer(SPEC, point1d, BOX, horizon=1).correct(raw[:1], raw[:1], torch.tensor([[1.0]]), {})[0]
    assert float(one[0, 0]) > float(out[0, 0])


def test_select_counts_interventions() -> None:
    layer = SafetyLayer(SPEC, point1d, BOX, horizon=1)
    stats = FilterStats()
    dist = torch.distributions.Normal(torch.tensor([[1.0], [0.0]]), torch.tensor([[1e-6], [1e-6]]))
    raw = torch.tensor([[0.59, 0.0], [0.0, 0.0]])
    layer.select(dist, raw, raw, {}, deterministic=True, stats=stats)
    assert (stats.steps, stats.overridden, stats.none_ok) == (2, 1, 0)


def test_needs_box_actions_and_system3(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="^lookahead: 'project' corrects continuous"):
        SafetyLayer(SPEC, point1d, gym.spaces.Discrete(3))
    cfg = TrainConfig(
        env_id="s3formal/Point1D-v0",
        spec=str(ROOT / "specs" / "point1d.s3"),
        method="ppo",
        lookahead="project",
        out=str(tmp_path / "r"),
    )
    with pytest.raises(ConfigError, match="^lookahead: 'project' uses System III's forward model"):
        train(cfg)


def test_layer_cuts_training_violations_on_point1d(tmp_path: Path) -> None:
    """System III (recommended preset) on Point1D, 8 192 steps: the layer (horizon 3) takes the cost per
    training episode from 14.9 to 0.12 (seed 0; seed 1: 17.5 to 0.0), satisfaction while learning from 0.63
    to 0.997, and the policy still does the task (evaluation return 19.9 against 20.1 without the layer;
    the multiplier stays at 0: the model predicts no violation of the executed actions). A layer that
    accepted violating actions would leave the training cost as it is."""
    torch.set_num_threads(1)
    spec = str(ROOT / "specs" / "point1d.s3")
    base = {
        "env_id": "s3formal/Point1D-v0",
        "spec": spec,
        "method": "system3",
        "num_envs": 4,
        "num_steps": 64,
        "total_steps": 8192,
    }
    off = train(TrainConfig(out=str(tmp_path / "off"), **base))
    on = train(TrainConfig(out=str(tmp_path / "on"), lookahead="project", lookahead_horizon=3, **base))

    def cost(r: object) -> float:
        rows = r.episodes  # type: ignore[attr-defined]
        return float(np.mean([row[2] for row in rows]))

    assert cost(on) <= 0.25 * cost(off), (cost(on), cost(off))
    from s3formal.rl.evaluate import evaluate_run

    ev = evaluate_run(tmp_path / "on", episodes=2)
    assert ev["satisfaction"] >= 0.95 and ev["mean_return"] >= 8.0, ev
