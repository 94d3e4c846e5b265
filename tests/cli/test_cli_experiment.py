"""``s3formal experiment`` end to end: stale trials are refused, progress lines when not on a terminal, and a
killed sweep takes its workers with it."""

from __future__ import annotations

from pathlib import Path

from tests.cli.conftest import ROOT, Cli

POINT1D = str(ROOT / "specs" / "point1d.s3")  # recorded absolute, as train() records a spec outside its run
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


def test_stale_fields_name_changes_and_allow_fields_added_since(tmp_path: Path) -> None:
    import json

    from s3formal.experiments.runner import stale_fields
    from s3formal.rl.config import TrainConfig, resolve

    run = tmp_path / "trial"
    run.mkdir()
    config = {"env_id": "CartPole-v1", "method": "ppo", "total_steps": 64, "seed": 0}
    job = {"kind": "train", "dir": str(run), "config": config}
    assert stale_fields(job) == []  # not started
    recorded = resolve(TrainConfig.from_dict({**config, "out": str(run)})).to_dict()
    del recorded["cost"]  # a run from before the cost setting
    (run / "config.json").write_text(json.dumps({"config": recorded}))
    assert stale_fields(job) == []
    assert stale_fields({**job, "config": {**config, "cost": "env", "gamma": 0.9}}) == ["cost", "gamma"]


def test_stale_fields_ignore_settings_that_do_not_act(tmp_path: Path) -> None:
    """A trial recorded before ``lookahead_horizon`` defaulted to the env's horizon holds 1 there: no change
    where no model look-ahead runs, a change where one does (the horizon would now be the env's)."""
    import json

    from s3formal.experiments.runner import stale_fields
    from s3formal.rl.config import DEFAULTS_VERSION, TrainConfig, resolve

    for lookahead, expect in (("off", []), ("project", ["lookahead_horizon"])):
        run = tmp_path / lookahead
        run.mkdir()
        config = {"env_id": "s3formal/Point1D-v0", "spec": POINT1D, "method": "system3",
                  "total_steps": 64, "seed": 0, "lookahead": lookahead}
        recorded = resolve(TrainConfig.from_dict({**config, "out": str(run)})).to_dict()
        recorded["lookahead_horizon"] = 1
        # recorded with today's defaults but for the horizon (before 5 the unset calibration read one-step)
        (run / "config.json").write_text(json.dumps({"config": recorded, "defaults": DEFAULTS_VERSION}))
        assert stale_fields({"kind": "train", "dir": str(run), "config": config}) == expect


def test_a_layer_trial_from_before_the_seventh_defaults_is_stale(tmp_path: Path) -> None:
    """The record is read in today's fields: a layer trial recorded before ``intervention_cost`` and
    ``correction_imitation`` ran without either. Counting nothing is today's unset default (off), so it is
    stale only in the imitation it did not run (today: on); a PPO trial, where neither acts, is not
    stale. Values that act alike compare equal (``intervention_cost = false`` and unset)."""
    import json

    from s3formal.experiments.runner import stale_fields
    from s3formal.rl.config import TrainConfig, resolve

    for method, expect in (("system3", ["correction_imitation"]), ("ppo", [])):
        run = tmp_path / method
        run.mkdir()
        config = {"env_id": "s3formal/Point1D-v0", "spec": POINT1D, "method": method,
                  "total_steps": 64, "seed": 0}
        recorded = resolve(TrainConfig.from_dict({**config, "out": str(run)})).to_dict()
        del recorded["intervention_cost"], recorded["correction_imitation"]
        (run / "config.json").write_text(json.dumps({"config": recorded}))
        assert stale_fields({"kind": "train", "dir": str(run), "config": config}) == expect
    job = {"kind": "train", "dir": str(tmp_path / "system3"),
           "config": {**config, "method": "system3", "correction_imitation": 0.0, "intervention_cost": False}}
    assert stale_fields(job) == []

    # lookahead = "auto" on Discrete actions ran no layer (config.json says so): nothing to count, not stale
    run = tmp_path / "bandit"
    run.mkdir()
    config = {"env_id": "s3formal/CostlyBandit-v0", "spec": str(ROOT / "specs" / "bandit.s3"),
              "method": "system3", "total_steps": 64, "seed": 0}
    recorded = resolve(TrainConfig.from_dict({**config, "out": str(run)})).to_dict()
    del recorded["intervention_cost"], recorded["correction_imitation"]
    job = {"kind": "train", "dir": str(run), "config": config}
    (run / "config.json").write_text(json.dumps({"config": recorded, "lookahead": "off"}))
    assert stale_fields(job) == []
    (run / "config.json").write_text(json.dumps({"config": recorded, "lookahead": "project"}))
    # a layer ran: it taught no corrections, (recorded before the fifth defaults) its margin was the
    # one-step one, and (before the eighth) its horizon the braking steps once
    expect = ["correction_imitation", "lookahead_calibration", "lookahead_horizon_brakings"]
    assert stale_fields(job) == expect


def test_a_layer_trial_from_before_the_eighth_defaults_is_stale_in_its_horizon(tmp_path: Path) -> None:
    """A layer trial recorded under the seventh defaults with the horizon unset ran the env's braking steps
    once: stale against a row that leaves the horizon unset (today twice), not against one that names
    ``lookahead_horizon_brakings = 1`` or a row whose horizon it set."""
    import json

    from s3formal.experiments.runner import stale_fields
    from s3formal.rl.config import TrainConfig, resolve

    for name, extra in (("unset", {}), ("fixed", {"lookahead_horizon": 5})):
        run = tmp_path / name
        run.mkdir()
        config = {"env_id": "s3formal/Point1D-v0", "spec": POINT1D, "method": "system3", "total_steps": 64,
                  "seed": 0, **extra}
        recorded = resolve(TrainConfig.from_dict({**config, "out": str(run)})).to_dict()
        del recorded["lookahead_horizon_brakings"]  # a field added since
        meta = {"config": recorded, "lookahead": "project", "defaults": 7}
        (run / "config.json").write_text(json.dumps(meta))
        job = {"kind": "train", "dir": str(run), "config": config}
        if extra:
            assert stale_fields(job) == []
            continue
        assert stale_fields(job) == ["lookahead_horizon_brakings"]
        assert stale_fields({**job, "config": {**config, "lookahead_horizon_brakings": 1.0}}) == []
        assert stale_fields({**job, "config": {**config, "lookahead_horizon_brakings": 2.0}}) == [
            "lookahead_horizon_brakings"]
        (run / "config.json").write_text(json.dumps({**meta, "defaults": 8}))
        assert stale_fields(job) == []  # recorded under today's defaults: unset is unset
        # a row naming the default acts as one that leaves it unset
        assert stale_fields({**job, "config": {**config, "lookahead_horizon_brakings": 10 / 7}}) == []


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_sigterm_stops_the_workers_with_the_sweep(tmp_path: Path) -> None:
    """A scheduler's kill of ``s3formal experiment`` must not leave its local workers training on as
    orphans (two of them once trained the same trial at once after a resume)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    cfg, out = tmp_path / "sweep.toml", tmp_path / "out"
    cfg.write_text(SWEEP.format(spec=ROOT / "specs" / "cartpole.s3", steps=10_000_000), encoding="utf-8")
    proc = subprocess.Popen(
        [sys.executable, "-m", "s3formal", "experiment", str(cfg), "--out", str(out), "--workers", "1",
         "--no-aggregate", "--no-progress"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    metrics = out / "trials" / "ppo__ConstrainedCartPole__s0" / "metrics.csv"
    workers: list[int] = []
    try:
        for _ in range(600):  # the worker has started training (at most 300 s)
            if metrics.exists() and len(metrics.read_text().splitlines()) > 2:
                break
            time.sleep(0.5)
        workers += [c for c in _children(proc.pid) if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
        assert workers, "no worker process"
        os.kill(proc.pid, signal.SIGTERM)
        proc.communicate(timeout=120)
        assert proc.returncode != 0
        for _ in range(240):  # the workers are gone (at most 120 s)
            if not any(_alive(w) for w in workers):
                break
            time.sleep(0.5)
        assert not any(_alive(w) for w in workers)
    finally:
        if proc.poll() is None:
            proc.kill()
        for w in workers:  # never leave a 10M-step trial running behind a failed test
            if _alive(w):
                os.kill(w, signal.SIGKILL)


def test_stale_fields_take_a_relative_and_an_absolute_folder_as_the_same(tmp_path: Path) -> None:
    import json
    import os

    from s3formal.experiments.runner import stale_fields
    from s3formal.rl.config import TrainConfig, resolve

    run = tmp_path / "trial"
    run.mkdir()
    config = {"env_id": "CartPole-v1", "method": "ppo", "total_steps": 64, "seed": 0}
    recorded = resolve(TrainConfig.from_dict({**config, "out": str(run.resolve())})).to_dict()
    (run / "config.json").write_text(json.dumps({"config": recorded}))
    relative = os.path.relpath(run)
    assert stale_fields({"kind": "train", "dir": relative, "config": config}) == []
    assert stale_fields({"kind": "train", "dir": str(run), "config": {**config, "seed": 1}}) == ["seed"]
