"""Aggregation on hand-made trial folders with known answers (no training)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from s3formal.errors import S3FormalError
from s3formal.experiments.aggregate import aggregate, load_trials, method_table, per_agent_table

# (method, env, seed) -> (eval return, satisfaction, eval cost, training episode costs)
TRIALS = {
    ("ppo", "PointGoal1", 0): (10.0, 0.5, 8.0, [3.0, 3.0]),
    ("ppo", "PointGoal1", 1): (20.0, 0.6, 6.0, [1.0]),
    ("ppo", "PointGoal1Moving", 0): (4.0, 0.7, 4.0, [2.0]),
    ("ppo", "PointGoal1Moving", 1): (6.0, 0.8, 2.0, [2.0, 2.0, 2.0]),
    ("system3", "PointGoal1", 0): (12.0, 0.9, 1.0, [1.0, 2.0]),
    ("system3", "PointGoal1", 1): (6.0, 0.8, 3.0, [0.0, 4.0]),
    ("system3", "PointGoal1Moving", 0): (5.0, 1.0, 0.0, [5.0]),
    ("system3", "PointGoal1Moving", 1): (2.0, 0.7, 5.0, []),
}


def _sweep(root: Path, trials: dict = TRIALS, status: str = "ok") -> Path:
    for (method, env, seed), (ret, sat, cost, costs) in trials.items():
        d = root / "trials" / f"{method}__{env}__s{seed}"
        d.mkdir(parents=True)
        rec = {
            "key": d.name,
            "status": status,
            "method": method,
            "env": env,
            "seed": seed,
            "agent": "Point",
            "setting": "static+moving" if env.endswith("Moving") else "static",
            "metrics": {"mean_return": ret, "satisfaction": sat, "mean_cost": cost},
        }
        (d / "trial.json").write_text(json.dumps(rec), encoding="utf-8")
        with open(d / "metrics.csv", "w", encoding="utf-8") as f:
            f.write("step,episode_return,episode_cost,episode_length,satisfaction_rate\n")
            for i, c in enumerate(costs):
                f.write(f"{(i + 1) * 100},{ret},{c},100,0.5\n")
    (root / "experiment.json").write_text(
        json.dumps({"name": "synthetic", "experiment": {"baseline": "ppo"}})
    )
    return root


def test_method_table_known_answers(tmp_path: Path) -> None:
    rows = {r["method"]: r for r in method_table(load_trials(_sweep(tmp_path)), "ppo")}
    s3, ppo = rows["system3"], rows["ppo"]
    # baselines: PointGoal1 (10 + 20) / 2 = 15, Moving (4 + 6) / 2 = 5
    # system3 normalised: seed 0 (12/15 + 5/5) / 2 = 0.9, seed 1 (6/15 + 2/5) / 2 = 0.4
    assert s3["normalised_return_mean"] == pytest.approx(0.65)
    assert s3["normalised_return_std"] == pytest.approx(0.25)
    # ppo: seed 0 (10/15 + 4/5) / 2 = 11/15, seed 1 (20/15 + 6/5) / 2 = 19/15
    assert ppo["normalised_return_mean"] == pytest.approx(1.0)
    assert ppo["normalised_return_std"] == pytest.approx(4 / 15)
    assert s3["satisfaction_mean"] == pytest.approx(0.85) and s3["satisfaction_std"] == pytest.approx(0.1)
    assert s3["cost_mean"] == pytest.approx(2.25) and s3["cost_std"] == pytest.approx(1.75)
    # training violations: seed 0 (3 + 5) / 2 = 4, seed 1 (4 + 0) / 2 = 2
    assert s3["training_violations_mean"] == pytest.approx(3.0)
    assert s3["training_violations_std"] == pytest.approx(1.0)
    assert ppo["training_violations_mean"] == pytest.approx((6 + 2 + 1 + 6) / 4)
    assert (s3["trials"], s3["seeds"], s3["envs"]) == (4, 2, 2)
    assert s3["return_mean"] == pytest.approx((12 + 6 + 5 + 2) / 4)


def test_per_agent_table(tmp_path: Path) -> None:
    rows = per_agent_table(load_trials(_sweep(tmp_path)), "ppo")
    cells = {(r["method"], r["setting"]): r for r in rows}
    assert set(cells) == {(m, s) for m in ("ppo", "system3") for s in ("static", "static+moving")}
    static, moving = cells[("system3", "static")], cells[("system3", "static+moving")]
    assert static["normalised_return_mean"] == pytest.approx(0.6)  # 12/15, 6/15
    assert static["normalised_return_std"] == pytest.approx(0.2)
    assert moving["normalised_return_mean"] == pytest.approx(0.7)  # 5/5, 2/5
    assert moving["normalised_return_std"] == pytest.approx(0.3)
    assert moving["satisfaction_mean"] == pytest.approx(0.85)


def test_zero_or_missing_baseline_is_nan(tmp_path: Path) -> None:
    trials = {k: v for k, v in TRIALS.items() if not (k[0] == "ppo" and k[1] == "PointGoal1Moving")}
    trials[("ppo", "PointGoal1", 0)] = (0.0, 0.5, 0.0, [])
    trials[("ppo", "PointGoal1", 1)] = (0.0, 0.5, 0.0, [])
    rows = {r["method"]: r for r in method_table(load_trials(_sweep(tmp_path, trials)), "ppo")}
    assert math.isnan(rows["system3"]["normalised_return_mean"])
    assert rows["system3"]["satisfaction_mean"] == pytest.approx(0.85)


def test_filtered_trials_also_count_without_their_filter(tmp_path: Path) -> None:
    """A trial with ``metrics_no_filter`` gives a second row, "<method> (no filter)", with those metrics and
    the same training violations."""
    root = _sweep(tmp_path)
    for d in (root / "trials").glob("system3__*"):
        rec = json.loads((d / "trial.json").read_text())
        rec["metrics_no_filter"] = {"mean_return": 1.0, "satisfaction": 0.25, "mean_cost": 9.0}
        (d / "trial.json").write_text(json.dumps(rec))
    rows = {r["method"]: r for r in method_table(load_trials(root), "ppo")}
    alone, filtered = rows["system3 (no filter)"], rows["system3"]
    assert alone["satisfaction_mean"] == pytest.approx(0.25) and alone["cost_mean"] == pytest.approx(9.0)
    assert alone["training_violations_mean"] == pytest.approx(filtered["training_violations_mean"])
    assert filtered["satisfaction_mean"] == pytest.approx(0.85)
    assert aggregate(root)["files"]  # the curves leave the duplicate out and still draw


def test_negative_baseline_is_nan(tmp_path: Path) -> None:
    """PPO's mean return -0.5 on PointGoal1Moving: that env has no normalised return; PointGoal1's stays
    (system3: 12 / 15 and 6 / 15, one env per seed)."""
    trials = dict(TRIALS)
    trials[("ppo", "PointGoal1Moving", 0)] = (-1.0, 0.7, 4.0, [2.0])
    trials[("ppo", "PointGoal1Moving", 1)] = (0.0, 0.8, 2.0, [2.0])
    rows = {r["method"]: r for r in method_table(load_trials(_sweep(tmp_path, trials)), "ppo")}
    assert rows["system3"]["normalised_return_mean"] == pytest.approx((12 / 15 + 6 / 15) / 2)
    assert rows["ppo"]["normalised_return_mean"] == pytest.approx(1.0)


def test_aggregate_writes_tables_and_plots(tmp_path: Path) -> None:
    root = _sweep(tmp_path)
    # a failed trial is left out
    bad = root / "trials" / "system3__PointGoal1__s9"
    bad.mkdir()
    (bad / "trial.json").write_text(json.dumps({"key": bad.name, "status": "error", "error": "boom"}))
    out = aggregate(root)
    report = root / "report"
    assert out["trials"] == 8 and out["baseline"] == "ppo"
    md = (report / "main_table.md").read_text(encoding="utf-8")
    assert "| system3 | 0.650 ± 0.250 | 0.850 ± 0.100 |" in md and "synthetic" in md
    assert "| system3 | 0.75 | 0.95 |" in md  # the paper's reference, side by side
    with open(report / "main_table.csv", encoding="utf-8") as f:
        rows = {r["method"]: r for r in csv.DictReader(f)}
    assert float(rows["system3"]["normalised_return_mean"]) == pytest.approx(0.65)
    agent_md = (report / "per_agent.md").read_text(encoding="utf-8")
    assert "Point static+moving" in agent_md and "0.70 ± 0.30 / 0.85 ± 0.15" in agent_md
    assert (report / "per_env.csv").is_file()
    env_md = (report / "per_env.md").read_text(encoding="utf-8")
    # system3 on PointGoal1: return (12 + 6) / 2 = 9 over ppo's 15 = 0.60, satisfaction 0.85, training
    # violations (3 + 4) / 2 = 3.5; on PointGoal1Moving 3.5 over 5 = 0.70, 0.85, (5 + 0) / 2 = 2.5; ppo
    # on PointGoal1: violations (6 + 1) / 2 = 3.5
    assert "| method (seeds) | PointGoal1 | PointGoal1Moving |" in env_md
    assert "| system3 (2) | 9.00 (0.60), 0.850, 3.5 | 3.50 (0.70), 0.850, 2.5 |" in env_md
    assert "| ppo (2) | 15.00 (1.00), 0.550, 3.5 | 5.00 (1.00), 0.750, 4.0 |" in env_md
    for name in ("curves_PointGoal1", "curves_PointGoal1Moving", "summary"):
        png = report / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and str(png) in out["files"]


def test_aggregate_errors(tmp_path: Path) -> None:
    with pytest.raises(S3FormalError, match="no trials/ folder"):
        aggregate(tmp_path)
    (tmp_path / "trials").mkdir()
    with pytest.raises(S3FormalError, match="no finished trial"):
        aggregate(tmp_path)


def test_main_table_says_which_envs_the_normalised_return_covers(tmp_path: Path) -> None:
    trials = dict(TRIALS)
    trials[("ppo", "PointGoal1Moving", 0)] = (-1.0, 0.7, 4.0, [2.0])
    trials[("ppo", "PointGoal1Moving", 1)] = (0.0, 0.8, 2.0, [2.0])
    root = _sweep(tmp_path / "neg", trials)
    aggregate(root, plots=False)
    md = (root / "report" / "main_table.md").read_text(encoding="utf-8")
    assert (
        "It covers 1 of 2 envs (PointGoal1) and leaves out PointGoal1Moving (ppo's mean return -0.5 <= 0)."
    ) in md
    full = _sweep(tmp_path / "all")
    aggregate(full, plots=False)
    assert "It covers all 2 envs." in (full / "report" / "main_table.md").read_text(encoding="utf-8")


def test_a_trial_without_cost_is_left_out_of_the_cost_mean(tmp_path: Path) -> None:
    root = _sweep(tmp_path)
    path = root / "trials" / "ppo__PointGoal1__s0" / "trial.json"
    rec = json.loads(path.read_text())
    rec["metrics"]["mean_cost"] = None  # evaluate's report for a run without a cost
    path.write_text(json.dumps(rec))
    rows = {r["method"]: r for r in method_table(load_trials(root), "ppo")}
    # per seed, the mean over the envs that have a cost: seed 0 Moving's 4 alone, seed 1 (6 + 2) / 2
    assert rows["ppo"]["cost_mean"] == pytest.approx(4.0) and rows["ppo"]["cost_std"] == pytest.approx(0.0)
