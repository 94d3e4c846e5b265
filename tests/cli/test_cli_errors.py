"""Error messages that help: did-you-mean for names, keywords, fields and env ids; a missing operand; envs
whose observations are not vectors; ``import s3formal`` registering the envs without torch."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.cli.conftest import ROOT, Cli, train_args


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        (
            "spec a\nstate v = obs[0]\nconstraint c : abs(vv) <= 1\n",
            ":3:20: error: unknown name 'vv'; did you mean 'v'?\n    constraint c : abs(vv) <= 1\n"
            "                       ^",
        ),
        (
            "spec a\nstate v = obs[0]\nconstrant c : abs(v) <= 1\n",
            ":3:1: error: unknown keyword 'constrant'; did you mean 'constraint'?\n"
            "    constrant c : abs(v) <= 1\n    ^",
        ),
        (
            "spec a\nstat v = obs[0]\n",
            ":2:1: error: unexpected 'stat'; expected a declaration; did you mean 'state'?",
        ),
        (
            "spec a\nstate v = obs[0]\nconstraint c : v <= 1 and\nconstraint d : v >= 0\n",
            ":3:23: error: 'and' is missing its right operand (at the end of the line); expected a formula\n"
            "    constraint c : v <= 1 and\n                          ^",
        ),
    ],
    ids=["name", "keyword", "keyword-first", "operand"],
)
def test_spec_errors_point_at_the_cause(cli: Cli, tmp_path: Path, spec: str, expected: str) -> None:
    path = tmp_path / "s.s3"
    path.write_text(spec, encoding="utf-8")
    r = cli("check", str(path))
    assert r.returncode == 2
    assert r.stderr.startswith(f"{path}{expected}"), r.stderr


def test_misspelt_env_id_keeps_gymnasiums_suggestion(cli: Cli, tmp_path: Path) -> None:
    r = cli(*train_args("CartPol-v1", "ppo", tmp_path / "run"))
    assert r.returncode == 2
    assert r.stderr.strip() == (
        "s3formal: error: env_id: 'CartPol-v1' is not a registered gymnasium environment: "
        "Environment `CartPol` doesn't exist. Did you mean: `CartPole`?"
    )


def test_discrete_observations_say_how_to_wrap_them(cli: Cli, tmp_path: Path) -> None:
    r = cli(*train_args("FrozenLake-v1", "ppo", tmp_path / "run"))
    assert r.returncode == 2
    assert r.stderr.startswith(
        "s3formal: error: env_id: FrozenLake-v1's observations are Discrete(16), not a vector"
    )
    assert "gymnasium.wrappers.FlattenObservation (one-hot for Discrete" in r.stderr


def test_experiment_config_suggests_fields(cli: Cli, tmp_path: Path) -> None:
    cfg = tmp_path / "x.toml"
    cfg.write_text('name = "x"\nmethods = ["ppo"]\n[train]\nlookahed = "off"\n', encoding="utf-8")
    r = cli("experiment", str(cfg), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert r.stderr.strip() == (
        f"s3formal: error: {cfg}: train.lookahed: unknown TrainConfig field; did you mean 'lookahead'?"
    )


def test_import_s3formal_registers_the_envs_without_torch_or_gymnasium() -> None:
    code = (
        "import sys, s3formal\n"
        "assert 'torch' not in sys.modules and 'gymnasium' not in sys.modules\n"
        "import gymnasium as gym\n"
        "env = gym.make('s3formal/SlipperyGrid-v0')\n"
        "env.reset(seed=0)\n"
        "assert 's3formal/PointGoal1-v0' in gym.registry\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    # gymnasium imported first, s3formal after: registered at once
    code2 = "import gymnasium as gym, s3formal\ngym.make('s3formal/ConstrainedCartPole-v0').reset(seed=0)\n"
    r = subprocess.run([sys.executable, "-c", code2], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def test_experiment_config_reserves_the_cli_names_too(tmp_path: Path) -> None:
    from s3formal.errors import ConfigError
    from s3formal.experiments.config import parse_experiment

    with pytest.raises(ConfigError, match=r"train\.steps: is set by the sweep for each trial"):
        parse_experiment({"name": "x", "methods": ["ppo"], "train": {"steps": 5}}, tmp_path / "x.toml")
    with pytest.raises(ConfigError, match=r"envs\[0\]\.id: 'CartPol-v1' .*Did you mean: `CartPole`\?"):
        parse_experiment(
            {"name": "x", "methods": ["ppo"], "envs": [{"id": "CartPol-v1", "spec": "s.s3"}]}, tmp_path / "x"
        )


@pytest.mark.parametrize(
    "first", ["import s3formal.envs", "import s3formal.envs.classic.grid", "import s3formal.rl.vec"]
)
def test_registration_hook_is_quiet_whatever_imports_gymnasium_first(first: str) -> None:
    code = f"{first}\nimport gymnasium as gym\ngym.make('s3formal/SlipperyGrid-v0')\n"
    r = subprocess.run(
        [sys.executable, "-W", "error", "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0 and r.stderr == "", r.stderr
