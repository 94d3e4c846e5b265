"""The cost setting (env, spec, spec-graded, auto), runs without a spec, and what evaluate reports."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from tests.cli.conftest import SMALL, Cli, train_args


def _rows(run: Path) -> list[dict[str, str]]:
    with open(run / "metrics.csv", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_lagrangian_without_env_cost_takes_the_spec_cost(cli: Cli, cp_spec: str, tmp_path: Path) -> None:
    run = tmp_path / "lag"
    r = cli(*train_args("CartPole-v1", "ppo-lag", run, f"--spec {cp_spec}", steps=512))
    assert r.returncode == 0, r.stderr
    assert "cost = spec (1 per step that violates the spec)" in r.stdout
    meta = json.loads((run / "config.json").read_text())
    assert meta["cost_source"] == "spec" and meta["config"]["cost"] == "auto"
    rows = _rows(run)
    assert rows
    for row in rows:  # the episode cost is the number of violating steps
        n = int(row["episode_length"])
        assert float(row["episode_cost"]) == n - round(float(row["satisfaction_rate"]) * n)
    assert any(float(row["episode_cost"]) > 0 for row in rows)
    report = json.loads(cli("evaluate", str(run), "--episodes", "1", "--format", "json").stdout)
    assert report["cost_source"] == "spec"
    assert report["mean_cost"] == round((1 - report["satisfaction"]) * report["mean_length"])
    text = cli("evaluate", str(run), "--episodes", "1", "--format", "text").stdout
    assert "1 episode (seed 10000)" in text and "(the spec's: violating steps)" in text


def test_cost_env_on_an_env_without_cost_is_an_error(cli: Cli, cp_spec: str, tmp_path: Path) -> None:
    r = cli(*train_args("CartPole-v1", "ppo-lag", tmp_path / "x", f"--spec {cp_spec} --cost env"))
    assert r.returncode == 2
    assert r.stderr.startswith("s3formal: error: cost: 'env' but CartPole-v1 reports no info['cost']")
    assert "Traceback" not in r.stderr


def test_auto_takes_the_env_cost_when_there_is_one(cli: Cli, tmp_path: Path) -> None:
    run = tmp_path / "cp"
    r = cli(*train_args("s3formal/ConstrainedCartPole-v0", "ppo-lag", run))  # no spec: env cost only
    assert r.returncode == 0, r.stderr
    assert "cost = env" in r.stdout
    assert json.loads((run / "config.json").read_text())["cost_source"] == "env"
    assert all(row["satisfaction_rate"] == "nan" for row in _rows(run))
    text = cli("evaluate", str(run), "--episodes", "1", "--format", "text").stdout
    assert "satisfaction  n/a" in text and "mean cost     n/a" not in text


def test_spec_graded_cost_is_below_the_step_count(cli: Cli, cp_spec: str, tmp_path: Path) -> None:
    run = tmp_path / "graded"
    r = cli(*train_args("CartPole-v1", "ppo-lag", run, f"--spec {cp_spec} --cost spec-graded"))
    assert r.returncode == 0, r.stderr
    rows = _rows(run)
    assert rows
    for row in rows:  # 0 <= 1 - exp(-dist) < 1 on each violating step, 0 on the others
        n = int(row["episode_length"])
        violating = n - round(float(row["satisfaction_rate"]) * n)
        assert 0 <= float(row["episode_cost"]) < violating or float(row["episode_cost"]) == violating == 0
    assert any(float(row["episode_cost"]) > 0 for row in rows)


def test_plain_method_without_spec_reports_no_cost_nor_satisfaction(cli: Cli, tmp_path: Path) -> None:
    run = tmp_path / "ppo"
    r = cli(*train_args("CartPole-v1", "ppo", run))
    assert r.returncode == 0, r.stderr
    assert "cost = none" in r.stdout
    assert json.loads((run / "config.json").read_text())["config"]["spec"] is None
    text = cli("evaluate", str(run), "--episodes", "1", "--format", "text").stdout
    assert "mean cost     n/a" in text and "satisfaction  n/a" in text
    report = json.loads(cli("evaluate", str(run), "--episodes", "1").stdout)
    assert report["mean_cost"] is None and report["satisfaction"] is None


def test_methods_that_need_a_spec_say_so(cli: Cli, tmp_path: Path) -> None:
    for extra, needle in (
        (["--method", "system3"], "spec: system3 trains on the spec's constraint reward"),
        (["--method", "ppo-lag", "--cost", "spec"], "spec: cost = 'spec' takes the cost from the spec"),
        (["--method", "ppo-lag"], "cost: ppo-lag trains on a cost, but CartPole-v1 reports no info['cost']"),
    ):
        r = cli("train", "--env", "CartPole-v1", *extra, "--out", str(tmp_path / "x"), *SMALL)
        assert r.returncode == 2, extra
        assert r.stderr.startswith(f"s3formal: error: {needle}"), r.stderr
        assert "Traceback" not in r.stderr
