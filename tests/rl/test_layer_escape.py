"""What the safety layer executes where nothing it tries is predicted safe (``lookahead_escape``): the
candidate of least mean violation (the default), or, from a state that already violates the spec, the
policy's own proposal (``"proposal-inside"``)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from s3formal import CompiledSpec, load_spec
from s3formal.errors import ConfigError
from s3formal.rl.config import TrainConfig, inert_fields, resolve
from s3formal.rl.filters import DEFAULT_ESCAPE, make_filter
from s3formal.rl.safety_layer import SafetyLayer
from tests.rl.conftest import assert_no_filter_refuses

ROOT = Path(__file__).resolve().parents[2]
POINT1D = str(ROOT / "specs" / "point1d.s3")
SPEC = CompiledSpec(load_spec(POINT1D))  # x <= 0.6
BOX = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)


def drift(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """A model by which the state drifts right by 0.05 a step whatever the action, plus 0.01 a: from
    x = 0.59 every action is predicted to cross x = 0.6 within two steps."""
    x = raw[:, 0] + 0.05 + 0.01 * torch.clamp(a[:, 0], -1, 1)
    return torch.stack([x, raw[:, 1]], -1)


def test_inside_the_spec_keeps_the_proposal_and_outside_the_least_violation() -> None:
    """Row 0 is inside (x = 0.65 > 0.6), row 1 outside (x = 0.59) and both are predicted unsafe for every
    action. By default both take the candidate of least mean violation (full reverse, -1); with
    ``proposal-inside`` row 0 keeps the proposal (0.8) and row 1 still takes the least violation. Both
    are counted as still unsafe."""
    raw = torch.tensor([[0.65, 0.0], [0.59, 0.0]])
    proposal = torch.tensor([[0.8], [0.8]])
    torch.manual_seed(0)
    layer = SafetyLayer(SPEC, drift, BOX, horizon=3)
    assert layer.escape == DEFAULT_ESCAPE == "least-violation"
    out, corrected, still = layer.correct(raw, raw, proposal, {})
    assert corrected.tolist() == [True, True] and still.tolist() == [True, True]
    assert out[:, 0].tolist() == pytest.approx([-1.0, -1.0])
    torch.manual_seed(0)
    layer.escape = "proposal-inside"
    out, corrected, still = layer.correct(raw, raw, proposal, {})
    assert still.tolist() == [True, True]
    assert out[0, 0].item() == pytest.approx(0.8) and out[1, 0].item() == pytest.approx(-1.0)


def test_a_safe_correction_wins_over_the_proposal_even_inside() -> None:
    """Inside the spec but with a safe way out (the exact Point1D dynamics from x = 0.601, v = -0.1), the
    layer still corrects: the proposal is kept only where nothing it tries is predicted safe."""

    def point1d(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        v = 0.8 * raw[:, 1] + 0.2 * torch.clamp(a[:, 0], -1, 1)
        return torch.stack([raw[:, 0] + 0.1 * v, v], -1)

    layer = SafetyLayer(SPEC, point1d, BOX, horizon=2)
    layer.escape = "proposal-inside"
    raw = torch.tensor([[0.601, -0.1]])
    out, corrected, still = layer.correct(raw, raw, torch.tensor([[1.0]]), {})
    assert corrected.tolist() == [True] and still.tolist() == [False]
    assert out[0, 0].item() < 1.0


def test_the_escape_setting_acts_on_the_layer_only(tmp_path: Path) -> None:
    base = {"env_id": "s3formal/Point1D-v0", "spec": POINT1D, "method": "system3", "out": str(tmp_path)}
    env = gym.make("s3formal/Point1D-v0")
    for escape in ("least-violation", "proposal-inside", None):
        cfg = resolve(TrainConfig(**base, lookahead_escape=escape))  # type: ignore[arg-type]
        layer = make_filter(cfg, SPEC, [env], env.action_space, predict=drift)
        assert isinstance(layer, SafetyLayer) and layer.escape == (escape or DEFAULT_ESCAPE)
    for bad, message in (
        ({"lookahead": "model"}, "acts on the safety layer only"),
        ({"lookahead": "off"}, "acts on the safety layer only"),
        ({"lookahead_escape": "brake"}, "must be 'least-violation' or 'proposal-inside'"),
    ):
        with pytest.raises(ConfigError, match=f"^lookahead_escape: {message}"):
            cfg = TrainConfig(**{**base, "lookahead_escape": "proposal-inside", **bad})  # type: ignore[arg-type]
            resolve(cfg)
    assert "lookahead_escape" in inert_fields(TrainConfig(lookahead="model"))
    assert_no_filter_refuses(tmp_path / "b", "lookahead_escape", "proposal-inside")
