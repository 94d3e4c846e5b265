"""``s3formal experiment`` end to end: stale trials are refused, progress lines when not on a terminal."""

from __future__ import annotations

from pathlib import Path

from tests.cli.conftest import ROOT, Cli

SWEEP = """
name = "stale"
methods = ["ppo"]
seeds = 1
eval_episodes = 1
[train]
num_envs = 2
num_steps = 32
update_epochs = 1
num_minibatches = 2
[[envs]]
id = "s3formal/ConstrainedCartPole-v0"
spec = "{spec}"
[scale.smoke]
steps = {steps}
"""


def test_a_changed_config_is_refused_until_rerun_changed(cli: Cli, tmp_path: Path) -> None:
    cfg, out = tmp_path / "sweep.toml", tmp_path / "out"
    spec = ROOT / "specs" / "cartpole.s3"
    cfg.write_text(SWEEP.format(spec=spec, steps=64), encoding="utf-8")
    args = ("experiment", str(cfg), "--out", str(out), "--workers", "1", "--no-aggregate")
    r = cli(*args)
    assert r.returncode == 0, r.stderr
    assert "1 trial, 0 already done, 1 ok, 0 failed" in r.stdout
    # not a terminal: one plain line per finished trial, no progress bar
    assert "sweep: [1/1] ppo__ConstrainedCartPole__s0: ok (return " in r.stderr
    assert "\r" not in r.stderr

    again = cli(*args)
    assert again.returncode == 0 and "1 already done" in again.stdout
    assert "sweep: 1/1 trials already done" in again.stderr

    cfg.write_text(SWEEP.format(spec=spec, steps=128), encoding="utf-8")
    r = cli(*args)
    assert r.returncode == 2
    assert r.stderr.startswith("s3formal: error: out: 1 trial in ")
    assert "ppo__ConstrainedCartPole__s0: total_steps" in r.stderr and "--rerun-changed" in r.stderr
    r = cli(*args, "--rerun-changed")
    assert r.returncode == 0, r.stderr
    assert "0 already done, 1 ok" in r.stdout
    recorded = out / "trials" / "ppo__ConstrainedCartPole__s0" / "config.json"
    assert '"total_steps": 128' in recorded.read_text()
    assert cli(*args, "--no-progress").stderr == ""
