"""The safety layer's plan (``lookahead_plan``): what follows the checked action over the horizon, the
action held (``"hold"``) or the best of it and constant backup actions (``"backup"``), on Point1D's exact
dynamics, where braking after a push can still stop short of the hazard that holding the push reaches."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from s3formal import CompiledSpec, load_spec
from s3formal.errors import ConfigError
from s3formal.rl.config import TrainConfig, inert_fields, resolve
from s3formal.rl.safety_layer import SafetyLayer, backup_actions

ROOT = Path(__file__).resolve().parents[2]
POINT1D = str(ROOT / "specs" / "point1d.s3")
SPEC = CompiledSpec(load_spec(POINT1D))  # x <= 0.6
BOX = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)


def point1d(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """Point1D's exact dynamics (without the position clip): v' = 0.8 v + 0.2 a, x' = x + 0.1 v'."""
    v = 0.8 * raw[:, 1] + 0.2 * torch.clamp(a[:, 0], -1, 1)
    return torch.stack([raw[:, 0] + 0.1 * v, v], -1)


def test_backup_actions_are_the_boxs_grid_up_to_three_dimensions() -> None:
    two = backup_actions(torch.tensor([-1.0, -2.0]), torch.tensor([1.0, 2.0]))
    assert two.shape == (9, 2)
    assert {tuple(r) for r in two.tolist()} == {(x, y) for x in (-1.0, 0.0, 1.0) for y in (-2.0, 0.0, 2.0)}
    one = backup_actions(torch.tensor([-1.0]), torch.tensor([1.0]))
    assert sorted(one[:, 0].tolist()) == [-1.0, 0.0, 1.0]
    eight = backup_actions(-torch.ones(8), torch.ones(8))
    assert torch.equal(eight, torch.zeros(1, 8))  # the centre alone (Doggo's pose-holding zero action)


def _rollout(s: torch.Tensor, first: float, then: float, steps: int) -> list[float]:
    xs = []
    for h in range(steps):
        s = point1d(s, s, torch.tensor([[first if h == 0 else then]]))
        xs.append(float(s[0, 0]))
    return xs


def test_backup_passes_a_push_that_braking_still_stops_and_hold_corrects_it() -> None:
    """From x = 0.5, v = 0.5 a full push held reaches the hazard within 4 steps, while a full brake after
    it stops at x = 0.5904: ``"backup"`` passes the push unchanged, ``"hold"`` corrects it. From x = 0.55
    the push crosses x = 0.6 on the first step and both correct it."""
    raw = torch.tensor([[0.5, 0.5], [0.55, 0.5]])
    push = torch.ones(2, 1)
    assert max(_rollout(raw[:1], 1.0, 1.0, 4)) > 0.6 > max(_rollout(raw[:1], 1.0, -1.0, 4))
    hold = SafetyLayer(SPEC, point1d, BOX, horizon=4)
    backup = SafetyLayer(SPEC, point1d, BOX, horizon=4)
    backup.set_plan("backup")
    assert (hold.plan, backup.plan) == ("hold", "backup")
    out_h, corr_h, _ = hold.correct(raw, raw, push, {})
    out_b, corr_b, still_b = backup.correct(raw, raw, push, {})
    assert corr_h.tolist() == [True, True] and corr_b.tolist() == [False, True]
    assert torch.equal(out_b[0], push[0])  # on-policy where a backup keeps it safe
    assert float(out_h[0, 0]) < 1.0
    # the backup's correction of the second push: its first step and the best backup after it are safe
    assert not bool(still_b[1])
    assert max(_rollout(raw[1:], float(out_b[1, 0]), -1.0, 4)) <= 0.6
    rho, then, held = backup.planned(raw[:1], raw[:1], push[:1], {})
    assert float(then[0, 0]) == -1.0 and not bool(held[0])  # the full brake
    assert float(rho.min()) == pytest.approx(0.6 - 0.5904, abs=1e-4)


def test_the_plan_takes_the_continuation_of_the_largest_worst_margin() -> None:
    """Far from the hazard every continuation is safe, and the plan's margins are those of the one whose
    worst predicted margin is largest (here the full brake); a margin the held push keeps would pass too."""
    layer = SafetyLayer(SPEC, point1d, BOX, horizon=4)
    layer.set_plan("backup")
    raw = torch.tensor([[-0.5, 0.0]])
    rho, then, held = layer.planned(raw, raw, torch.tensor([[0.3]]), {})
    assert not bool(held[0]) and float(then[0, 0]) == -1.0
    xs = _rollout(raw, 0.3, -1.0, 4)
    assert rho[0].tolist() == pytest.approx([0.6 - x for x in xs], abs=1e-5)
    with pytest.raises(ConfigError, match="^lookahead_plan: must be one of hold, backup"):
        layer.set_plan("brake")


def test_the_plan_setting_acts_on_the_layer_only(tmp_path: Path) -> None:
    from s3formal.rl.filters import DEFAULT_PLAN, make_filter

    base = {"env_id": "s3formal/Point1D-v0", "spec": POINT1D, "method": "system3", "out": str(tmp_path)}
    env = gym.make("s3formal/Point1D-v0")
    for plan in ("hold", "backup", None):
        cfg = resolve(TrainConfig(**base, lookahead_plan=plan))  # type: ignore[arg-type]
        layer = make_filter(cfg, SPEC, [env], env.action_space, predict=point1d)
        assert isinstance(layer, SafetyLayer) and layer.plan == (plan or DEFAULT_PLAN)
    for bad, message in (({"lookahead": "model"}, "acts on the safety layer only"),
                         ({"lookahead": "off"}, "acts on the safety layer only"),
                         ({"lookahead_plan": "brake"}, "must be 'hold' or 'backup'")):
        with pytest.raises(ConfigError, match=f"^lookahead_plan: {message}"):
            resolve(TrainConfig(**{**base, "lookahead_plan": "backup", **bad}))  # type: ignore[arg-type]
    assert "lookahead_plan" in inert_fields(TrainConfig(lookahead="model"))
    # recorded before the setting: the layer held the action, which the unset default still does, and an
    # "auto" run on Discrete actions (which ran no layer) resumes without a plan it would refuse
    old = {"env_id": "s3formal/CostlyBandit-v0", "method": "system3", "lookahead": "auto"}
    assert TrainConfig.from_record(old).lookahead_plan is None and DEFAULT_PLAN == "hold"
