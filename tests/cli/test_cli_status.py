"""``s3formal experiment CONFIG --status``: each trial's state read from the sweep's folder, with nothing
run, cleared or written."""

from __future__ import annotations

import json
from pathlib import Path

from tests.cli.conftest import ROOT, Cli

SWEEP = """
name = "status"
methods = ["ppo"]
seeds = 5
eval_episodes = 1
[train]
num_envs = 2
num_steps = 32
update_epochs = 1
num_minibatches = 2
checkpoint_every = 1
gamma = {gamma}
[[envs]]
id = "s3formal/ConstrainedCartPole-v0"
spec = "{spec}"
[scale.smoke]
steps = 192
"""


def _sweep(tmp_path: Path, gamma: float = 0.99) -> Path:
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(SWEEP.format(spec=ROOT / "specs" / "cartpole.s3", gamma=gamma), encoding="utf-8")
    return cfg


def _listing(stdout: str) -> dict[str, str]:
    """The per-trial lines: key -> the rest of the line."""
    rows = [line.split(None, 1) for line in stdout.splitlines()[1:]]
    return {key: rest for key, rest in rows}


def test_each_state_is_read_from_the_folder_and_nothing_is_written(cli: Cli, tmp_path: Path) -> None:
    from s3formal.experiments.config import load_experiment
    from s3formal.experiments.runner import run_trial, select_jobs
    from s3formal.rl.config import TrainConfig
    from s3formal.rl.train import train

    cfg, out = _sweep(tmp_path), tmp_path / "out"
    args = ("experiment", str(cfg), "--out", str(out), "--status")
    r = cli(*args)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[0] == f"{out}: 5 trials: 5 not started"
    assert not out.exists()  # a status writes nothing, not even the folder

    _, jobs = select_jobs(load_experiment(cfg), "smoke", out)
    assert [j["seed"] for j in jobs] == [0, 1, 2, 3, 4]
    done = run_trial(jobs[0])  # finished
    assert done["status"] == "ok"
    train(TrainConfig.from_dict({**jobs[1]["config"], "out": jobs[1]["dir"]}), stop_after=1)  # 64 steps in
    Path(jobs[2]["dir"]).mkdir(parents=True)
    (Path(jobs[2]["dir"]) / "trial.json").write_text(json.dumps({"status": "error", "error": "boom"}))
    Path(jobs[3]["dir"]).mkdir(parents=True)
    (Path(jobs[3]["dir"]) / "metrics.csv").write_text("step,return\n")  # logs, no checkpoint: restarts
    before = sorted(p.relative_to(out) for p in out.rglob("*"))

    r = cli(*args)
    assert r.returncode == 0, r.stderr
    head = f"{out}: 5 trials: 1 done, 1 failed, 1 resumable, 1 restarts, 1 not started"
    assert r.stdout.splitlines()[0] == head
    rows = _listing(r.stdout)
    m = done["metrics"]
    assert rows["ppo__ConstrainedCartPole__s0"] == (
        f"done (test return {m['mean_return']:.2f}, satisfaction {m['satisfaction']:.3f})"
    )
    assert rows["ppo__ConstrainedCartPole__s1"] == "resumable (at 64 of 192 steps)"
    assert rows["ppo__ConstrainedCartPole__s2"] == "failed"
    assert rows["ppo__ConstrainedCartPole__s3"] == "restarts"
    assert rows["ppo__ConstrainedCartPole__s4"] == "not started"
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before  # nothing cleared or written

    # a changed configuration: the recorded trials are stale, and named so; the run would refuse them
    changed = _sweep(tmp_path, gamma=0.9)
    r = cli("experiment", str(changed), "--out", str(out), "--status")
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[0].endswith("1 restarts, 1 not started, 2 stale")
    rows = _listing(r.stdout)
    assert rows["ppo__ConstrainedCartPole__s0"].endswith("; stale in gamma")
    assert rows["ppo__ConstrainedCartPole__s1"] == "resumable (at 64 of 192 steps); stale in gamma"
    assert "stale" not in rows["ppo__ConstrainedCartPole__s4"]


def test_run_flags_are_refused_and_a_foreign_folder_is_named(cli: Cli, tmp_path: Path) -> None:
    cfg, out = _sweep(tmp_path), tmp_path / "out"
    for flag in (["--workers", "2"], ["--rerun-changed"], ["--no-aggregate"], ["--backend", "ray"]):
        r = cli("experiment", str(cfg), "--out", str(out), "--status", *flag)
        assert r.returncode == 2
        name = flag[0]
        assert r.stderr.strip() == (
            f"s3formal: error: status: {name} acts on a run, and --status runs nothing; leave {name} out"
        )
    out.mkdir()
    (out / "experiment.json").write_text(json.dumps({"name": "other", "scale": "smoke"}))
    r = cli("experiment", str(cfg), "--out", str(out), "--status")
    assert r.returncode == 2 and "holds the sweep 'other' at scale 'smoke'" in r.stderr
    r = cli("experiment", str(cfg), "--out", str(tmp_path / "new"), "--status", "--methods", "a2c")
    assert r.returncode == 2 and "methods: 'a2c': the rows of 'status' are ppo" in r.stderr
