"""``s3formal evaluate`` and ``s3formal plot`` on tiny runs (subprocesses, as a user runs them)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import CARTPOLE, GRID, ROOT, tiny

from s3formal.cli.main import main
from s3formal.rl.train import train


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "s3formal", *args], cwd=ROOT, capture_output=True, text=True, timeout=120
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    base = tmp_path_factory.mktemp("runs")
    a, b = base / "seed0", base / "seed1"
    p = _cli(
        "train", "--env", GRID[0], "--spec", GRID[1], "--method", "ppo", "--steps", "400", "--out", str(a),
        "--set", "num_envs=2", "--set", "num_steps=50", "--set", "update_epochs=2",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "trained ppo for 400 steps (4 updates)" in p.stdout and "4/4" in p.stderr  # the progress bar
    train(tiny(GRID, "ppo", b, seed=1))
    return [a, b]


def test_evaluate_json(runs: list[Path], capsys: pytest.CaptureFixture[str]) -> None:
    p = _cli("evaluate", str(runs[0]), "--episodes", "3", "--format", "json")
    assert p.returncode == 0, p.stderr
    report = json.loads(p.stdout)
    assert report["episodes"] == 3 and report["method"] == "ppo" and report["env_id"] == GRID[0]
    assert 0.0 <= report["satisfaction"] <= 1.0 and 0.0 <= report["success_rate"] <= 1.0
    assert report["mean_length"] >= 1 and report["mean_cost"] >= 0.0
    # deterministic policy and seeds: the same report again (in-process; json is the default format)
    assert main(["evaluate", str(runs[0]), "--episodes", "3"]) == 0
    assert json.loads(capsys.readouterr().out) == report


def test_evaluate_text_and_errors(
    runs: list[Path], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["evaluate", str(runs[1]), "--episodes", "2", "--format", "text"]) == 0
    out = capsys.readouterr().out
    assert "2 episodes" in out and "satisfaction" in out and "success rate" in out
    assert main(["evaluate", str(tmp_path), "--episodes", "2"]) == 2
    assert "holds no run" in capsys.readouterr().err


def test_plot(runs: list[Path], tmp_path: Path) -> None:
    png = tmp_path / "curves.png"
    p = _cli("plot", *map(str, runs), "--out", str(png))
    assert p.returncode == 0, p.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000


def test_tensorboard_missing_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # as if tensorboard were absent
    args = ["train", "--env", GRID[0], "--spec", GRID[1], "--method", "ppo", "--steps", "100"]
    assert main([*args, "--out", str(tmp_path / "r"), "--tensorboard"]) == 2
    assert "tensorboard: logging to TensorBoard needs the tensorboard package" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_tensorboard_logs_updates_and_episodes(tmp_path: Path) -> None:
    """With tensorboard installed (the dev extra), ``--tensorboard`` writes event files holding every update's
    statistics and the episodes' return, cost and satisfaction."""
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    args = ["train", "--env", CARTPOLE[0], "--spec", CARTPOLE[1], "--method", "system3", "--steps", "1024"]
    assert main([*args, "--out", str(tmp_path / "r"), "--tensorboard", "--no-progress"]) == 0
    acc = EventAccumulator(str(tmp_path / "r" / "tensorboard"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"episode/return", "episode/cost", "episode/satisfaction_rate", "model/mse", "loss/policy"} <= tags
    updates = (tmp_path / "r" / "updates.jsonl").read_text().splitlines()
    assert len(acc.Scalars("model/mse")) == len(updates)
