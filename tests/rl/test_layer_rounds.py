"""``lookahead_rounds``: the most linearisation rounds of one correction of the safety layer (its SQP's
cap; 5 when unset, as before the setting existed)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from s3formal import CompiledSpec, load_spec, parse_spec
from s3formal.errors import ConfigError
from s3formal.rl.config import TrainConfig, inert_fields, resolve
from s3formal.rl.filters import DEFAULT_ROUNDS, make_filter
from s3formal.rl.safety_layer import SafetyLayer
from tests.rl.conftest import assert_no_filter_refuses

ROOT = Path(__file__).resolve().parents[2]
POINT1D = str(ROOT / "specs" / "point1d.s3")
WALL = CompiledSpec(
    parse_spec(
        "spec wall\nstate x = obs[0] in [-2, 2]\nstate y = obs[1] in [-2, 2]\nconstraint wall : x <= 0.48\n"
    )
)


def bent(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """``x' = x + 0.1 tanh(a)``: curved in the action; one linearisation overshoots the nearest safe one."""
    return raw + 0.1 * torch.tanh(a)


def _point1d(out: Path, **settings: object) -> TrainConfig:
    """System III on Point1D with ``settings``, resolved."""
    base = {"env_id": "s3formal/Point1D-v0", "spec": POINT1D, "method": "system3", "out": str(out)}
    return resolve(TrainConfig(**{**base, **settings}))  # type: ignore[arg-type]


def _wall_layer(tmp_path: Path, rounds: int | None) -> SafetyLayer:
    cfg = _point1d(tmp_path, lookahead_horizon=1, lookahead_rounds=rounds)
    box = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    layer = make_filter(cfg, WALL, [gym.make(cfg.env_id)], box, predict=bent)
    assert isinstance(layer, SafetyLayer)
    return layer


def test_the_rounds_set_how_near_the_correction_gets(tmp_path: Path) -> None:
    """Unset: 5 rounds, which reach the nearest safe action ``atanh(0.29)``. One round: the first
    linearisation's answer, safe but farther from the proposal. Two: nearer than one, not yet there."""
    raw = torch.tensor([[0.45, 0.0]])
    proposal = torch.tensor([[1.0, 0.5]])
    got = {}
    for rounds in (None, 1, 2):
        layer = _wall_layer(tmp_path / str(rounds), rounds)
        assert layer.iters == (rounds or DEFAULT_ROUNDS)
        out, corrected, still = layer.correct(raw, raw, proposal, {})
        assert corrected.tolist() == [True] and not bool(still.any())
        assert float(bent(raw, raw, out)[0, 0]) <= 0.48  # every cap ends on a safe action here
        got[rounds] = float(out[0, 0])
    nearest = float(np.arctanh(0.29))
    assert DEFAULT_ROUNDS == 5 and got[None] == pytest.approx(nearest, abs=1e-4)
    assert got[1] < got[2] < got[None]  # each round moves the correction up towards the nearest safe one
    assert got[1] < nearest - 0.05


def test_the_setting_is_checked_and_acts_on_the_layer_only(tmp_path: Path) -> None:
    assert _point1d(tmp_path, lookahead_rounds=3).lookahead_rounds == 3
    for bad, message in (
        ({"lookahead_rounds": 0}, "must be an integer >= 1, got 0"),
        ({"lookahead_rounds": 2.5}, "must be an integer >= 1, got 2.5"),
        ({"lookahead_rounds": True}, "must be an integer >= 1, got True"),
        ({"lookahead": "model"}, "acts on the safety layer only"),
        ({"lookahead": "off"}, "acts on the safety layer only"),
    ):
        with pytest.raises(ConfigError, match=f"^lookahead_rounds: {message}"):
            _point1d(tmp_path, **{"lookahead_rounds": 3, **bad})
    assert "lookahead_rounds" in inert_fields(TrainConfig(lookahead="model"))
    assert "lookahead_rounds" not in inert_fields(TrainConfig(lookahead="project"))
    assert_no_filter_refuses(tmp_path / "b", "lookahead_rounds", 2)


def test_a_run_records_and_uses_its_rounds(tmp_path: Path) -> None:
    """``s3formal train`` with the setting: config.json keeps it and the run's layer is built with it."""
    from s3formal.rl.normalize import RunningNorm
    from s3formal.rl.train import attach_filter, build_algorithm

    cfg = _point1d(tmp_path, lookahead_rounds=2)
    assert cfg.to_dict()["lookahead_rounds"] == 2
    assert TrainConfig.from_record(cfg.to_dict()).lookahead_rounds == 2
    env = gym.make(cfg.env_id)
    spec = CompiledSpec(load_spec(POINT1D))
    algo = build_algorithm(cfg, env.observation_space, env.action_space, spec)
    attach_filter(algo, [env], RunningNorm(2, enabled=False))
    assert algo.filter.iters == 2  # type: ignore[attr-defined]
