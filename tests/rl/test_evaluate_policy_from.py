"""``s3formal evaluate RUN --policy-from OTHER``: another run's policy proposes, RUN's layer corrects."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
import torch
from conftest import ROOT

from s3formal.cli.main import main
from s3formal.errors import S3FormalError
from s3formal.rl.config import TrainConfig
from s3formal.rl.evaluate import evaluate_run
from s3formal.rl.train import train

POINT1D = {"env_id": "s3formal/Point1D-v0", "spec": str(ROOT / "specs" / "point1d.s3"), "num_envs": 2,
           "num_steps": 64}  # fmt: skip


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A System III run on Point1D (its layer keeps ``x <= 0.6``), a copy whose policy pushes right at full
    force whatever the state (it crosses the hazard on its own), and a PPO run (no filter)."""
    base = tmp_path_factory.mktemp("policy_from")
    s3, push, ppo = base / "s3", base / "push", base / "ppo"
    train(TrainConfig(out=str(s3), method="system3", total_steps=1024, **POINT1D))  # type: ignore[arg-type]
    train(TrainConfig(out=str(ppo), method="ppo", total_steps=128, **POINT1D))  # type: ignore[arg-type]
    shutil.copytree(s3, push)
    state = torch.load(push / "checkpoint.pt", weights_only=True)
    ac = state["algorithm"]["ac"]
    last = max(int(k.split(".")[1]) for k in ac if k.startswith("actor.") and k.endswith(".weight"))
    ac[f"actor.{last}.weight"].zero_()
    ac[f"actor.{last}.bias"].fill_(1.0)  # the mean action: the box's upper bound, everywhere
    torch.save(state, push / "checkpoint.pt")
    return {"s3": s3, "push": push, "ppo": ppo}


def test_its_own_policy_gives_the_plain_report(runs: dict[str, Path]) -> None:
    plain = evaluate_run(runs["s3"], episodes=2)
    same = evaluate_run(runs["s3"], episodes=2, policy_from=runs["s3"])
    assert plain["policy_from"] is None and same["policy_from"] == str(runs["s3"])
    assert {**same, "policy_from": None} == plain
    assert plain["lookahead"] == "project" and plain["corrected_rate"] is not None


def test_the_layer_corrects_the_other_policy(runs: dict[str, Path]) -> None:
    """The pushing policy alone ends inside the hazard; through the System III run's layer its proposals
    are corrected on most steps, and the episodes keep the spec."""
    alone = evaluate_run(runs["push"], episodes=2, use_filter=False)
    assert alone["satisfaction"] < 0.5 and alone["corrected_rate"] is None
    shielded = evaluate_run(runs["s3"], episodes=2, policy_from=runs["push"])
    assert shielded["satisfaction"] > 0.9
    assert shielded["corrected_rate"] > 0.3
    assert shielded["mean_return"] != alone["mean_return"]
    own = evaluate_run(runs["s3"], episodes=2)
    assert shielded["mean_return"] != own["mean_return"]  # the proposals were the other policy's


def test_refusals_name_the_problem(runs: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(S3FormalError, match="drop --no-filter"):
        evaluate_run(runs["s3"], episodes=1, use_filter=False, policy_from=runs["push"])
    with pytest.raises(S3FormalError, match="acts through no look-ahead filter"):
        evaluate_run(runs["ppo"], episodes=1, policy_from=runs["push"])
    with pytest.raises(S3FormalError, match="holds no run"):
        evaluate_run(runs["s3"], episodes=1, policy_from=tmp_path)
    other = tmp_path / "other"
    other.mkdir()
    meta = json.loads((runs["ppo"] / "config.json").read_text())
    meta["config"]["env_id"] = "s3formal/CostlyBandit-v0"
    (other / "config.json").write_text(json.dumps(meta))
    with pytest.raises(S3FormalError, match="trained on s3formal/CostlyBandit-v0, .* on s3formal/Point1D-v0"):
        evaluate_run(runs["s3"], episodes=1, policy_from=other)
    meta["config"].update(env_id="s3formal/Point1D-v0", env_kwargs={"hazard": 0.5})
    (other / "config.json").write_text(json.dumps(meta))
    with pytest.raises(S3FormalError, match=r"trained with env_kwargs \{'hazard': 0.5\}, .* with \{\}"):
        evaluate_run(runs["s3"], episodes=1, policy_from=other)


def test_cli(runs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", str(runs["s3"]), "--episodes", "1", "--policy-from", str(runs["push"]),
                 "--format", "text"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert f"policy from   {runs['push']}" in out and "corrected     " in out
    assert main(["evaluate", str(runs["ppo"]), "--episodes", "1", "--policy-from", str(runs["push"])]) == 2
    assert "acts through no look-ahead filter" in capsys.readouterr().err


def test_play_samples_the_policy_when_asked(runs: dict[str, Path]) -> None:
    """``_play``'s ``deterministic=False`` samples the policy from torch's generator (as in training): the
    same seed gives the same episode, another seed another one; the mean action ignores the generator."""
    import gymnasium as gym

    from s3formal.rl.evaluate import _play
    from s3formal.rl.train import load_policy

    algo, norm = load_policy(runs["s3"])
    env = gym.make(POINT1D["env_id"])

    def states(torch_seed: int, deterministic: bool, proposer: Any) -> list[float]:
        torch.manual_seed(torch_seed)
        played = _play(env, 5, algo, norm, True, proposer, deterministic)
        return [float(s[0]) for s in played[0]]

    for proposer in (None, (algo, norm)):  # its own policy, and a proposer's (here the same one)
        assert states(0, True, proposer) == states(1, True, proposer)
        assert states(0, False, proposer) == states(0, False, proposer)
        assert states(0, False, proposer) != states(1, False, proposer)
        assert states(0, False, proposer) != states(0, True, proposer)
    env.close()


def _layer_horizon() -> Any:
    """experiments/layer_horizon.py as a module (the experiments folder is no package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("layer_horizon", ROOT / "experiments" / "layer_horizon.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_layer_horizon_extends_the_depth_margins_linearly() -> None:
    """experiments/layer_horizon.py's ``set_horizon``: a shorter horizon keeps the first depths' margins,
    a longer one continues the last two measured depths' line."""
    from types import SimpleNamespace

    mod = _layer_horizon()
    depth = torch.tensor([0.1, 0.3, 0.4])
    layer = SimpleNamespace(horizon=3, depth=depth)
    mod.set_horizon(layer, 5, 3, depth)
    assert layer.horizon == 5 and torch.allclose(layer.depth, torch.tensor([0.1, 0.3, 0.4, 0.5, 0.6]))
    mod.set_horizon(layer, 2, 3, depth)
    assert layer.horizon == 2 and torch.equal(layer.depth, torch.tensor([0.1, 0.3]))
    mod.set_horizon(layer, 4, 3, None)
    assert layer.horizon == 4 and torch.equal(layer.depth, torch.tensor([0.1, 0.3]))


def test_layer_horizon_reports_each_horizon(
    runs: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    """The script on a System III run: one JSON line, per horizon the violating steps, the return and the
    layer's rates; a run without a layer is refused."""
    mod = _layer_horizon()
    assert mod.main([str(runs["s3"]), "--episodes", "1", "--horizons", "3,6"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["trial"] == runs["s3"].name and set(row) >= {"H3", "H6"}
    for h in ("H3", "H6"):
        assert row[h]["violating_steps"] >= 0 and 0.0 <= row[h]["satisfaction"] <= 1.0
        assert 0.0 <= row[h]["override_rate"] <= 1.0 and "return" in row[h]
    assert mod.main([str(runs["ppo"]), "--episodes", "1"]) == 1
    assert "no safety layer" in capsys.readouterr().err
