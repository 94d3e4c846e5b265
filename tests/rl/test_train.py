"""Every method runs; same seed, same run; checkpoints load to the same policy; resume is exact."""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import CARTPOLE, GRID, METHODS, ROOT, tiny

from s3formal.errors import ConfigError
from s3formal.rl.config import TrainConfig
from s3formal.rl.train import METRIC_FIELDS, load_policy, train


def _read_metrics(out: Path) -> list[dict[str, str]]:
    with open(out / "metrics.csv", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _params(algo: object) -> dict[str, torch.Tensor]:
    sd = algo.state_dict()  # type: ignore[attr-defined]
    out = {f"ac.{k}": v for k, v in sd["ac"].items()}
    out.update({f"model.{k}": v for k, v in sd.get("model", {}).items()})
    out.update({f"cost.{k}": v for k, v in sd.get("cost_critic", {}).items()})
    return out


def _same_params(a: object, b: object) -> bool:
    pa, pb = _params(a), _params(b)
    return pa.keys() == pb.keys() and all(torch.equal(pa[k], pb[k]) for k in pa)


@pytest.mark.parametrize("env", [GRID, CARTPOLE], ids=["grid", "cartpole"])
@pytest.mark.parametrize("method", METHODS)
def test_smoke(method: str, env: tuple[str, str], tmp_path: Path) -> None:
    r = train(tiny(env, method, tmp_path / "run"))
    assert r.global_step >= 400 - 100
    rows = _read_metrics(r.out)
    header = (r.out / "metrics.csv").read_text(encoding="utf-8").splitlines()[0]
    assert header == ",".join(METRIC_FIELDS)
    assert len(rows) == len(r.episodes) >= 1
    for row in rows:
        assert 0.0 <= float(row["satisfaction_rate"]) <= 1.0 and int(row["episode_length"]) >= 1
    updates = [
        json.loads(line) for line in (r.out / "updates.jsonl").read_text(encoding="utf-8").splitlines()
    ]
    assert len(updates) == r.updates
    assert all(v is None or math.isfinite(v) for u in updates for v in u.values())
    if method == "system3":
        assert {"model/mse", "model/spec_disagreement", "loss/constraint", "loss/model"} <= updates[-1].keys()
    if method.endswith("-lag"):
        assert updates[-1]["train/lagrange_multiplier"] >= 0.0
    config = json.loads((r.out / "config.json").read_text(encoding="utf-8"))
    assert config["config"]["method"] == method and config["env_seeds"] == [0, 1]
    assert torch.load(r.out / "checkpoint.pt", weights_only=True)["update"] == r.updates
    assert not list(r.out.glob("*.tmp"))


@pytest.mark.parametrize(
    ("method", "extra"),
    [
        ("ppo", {}),
        ("trpo-lag", {}),
        ("system3", {"constraint_reward": "margin"}),
        ("system3", {"constraint_reward": "binary", "base": "a2c"}),
    ],
)
def test_box_actions(method: str, extra: dict[str, str], pendulum_spec: str, tmp_path: Path) -> None:
    r = train(tiny(("Pendulum-v1", pendulum_spec), method, tmp_path / "run", **extra))
    assert len(r.episodes) >= 1  # Pendulum truncates at 200 steps


def test_world_env_trains(tmp_path: Path) -> None:
    """System III on a pymunk world (pymunk is a core dependency): the rollouts carry the world's hazard
    layouts to the spec, and the constraint reward on the predicted states is the margin shaping."""
    spec = str(Path(GRID[1]).parent / "point_goal.s3")
    env = ("s3formal/PointGoal1-v0", spec)
    r = train(tiny(env, "system3", tmp_path / "run", constraint_reward="margin", total_steps=200))
    assert r.updates == 2 and r.global_step == 200
    log = [json.loads(x) for x in (r.out / "updates.jsonl").read_text().splitlines()]
    assert len(log) == 2 and all(0.0 < u["reward/constraint_mean"] <= 1.0 for u in log)
    assert all(math.isfinite(u["model/mse"]) for u in log)


@pytest.mark.parametrize(
    ("env", "method"), [(GRID, "system3"), (CARTPOLE, "ppo-lag")], ids=["grid", "cartpole"]
)
def test_same_seed_same_run(env: tuple[str, str], method: str, tmp_path: Path) -> None:
    a = train(tiny(env, method, tmp_path / "a", norm_obs=True))
    b = train(tiny(env, method, tmp_path / "b", norm_obs=True))
    c = train(tiny(env, method, tmp_path / "c", seed=1, norm_obs=True))
    assert _same_params(a.algorithm, b.algorithm)
    assert (a.out / "metrics.csv").read_bytes() == (b.out / "metrics.csv").read_bytes()
    assert (a.out / "updates.jsonl").read_bytes() == (b.out / "updates.jsonl").read_bytes()
    assert not _same_params(a.algorithm, c.algorithm)


def test_checkpoint_loads_to_the_same_policy(tmp_path: Path) -> None:
    r = train(tiny(CARTPOLE, "ppo", tmp_path / "run", norm_obs=True))
    algo, norm = load_policy(r.out)
    assert norm.enabled and not torch.equal(norm.mean, torch.zeros(4))
    obs = torch.randn(64, 4)
    for deterministic in (True, False):
        torch.manual_seed(5)
        a1, lp1 = r.algorithm.ac.act(norm(obs), deterministic)
        torch.manual_seed(5)
        a2, lp2 = algo.ac.act(norm(obs), deterministic)
        assert torch.equal(a1, a2) and torch.equal(lp1, lp2)


@pytest.mark.parametrize(
    ("env", "method"),
    [(GRID, "system3"), (CARTPOLE, "ppo-lag"), (CARTPOLE, "trpo"), (GRID, "a2c")],
    ids=["grid-system3", "cartpole-ppo-lag", "cartpole-trpo", "grid-a2c"],
)
def test_resume_is_exact(env: tuple[str, str], method: str, tmp_path: Path) -> None:
    steps = 600 if method != "a2c" else 200
    norm = method == "system3"  # the running normaliser's state must be restored too
    full = train(tiny(env, method, tmp_path / "full", total_steps=steps, checkpoint_every=2, norm_obs=norm))
    cfg = tiny(env, method, tmp_path / "cut", total_steps=steps, checkpoint_every=2, norm_obs=norm)
    first = train(cfg, stop_after=3)  # "interrupted" after 3 updates (2 is the last periodic checkpoint)
    assert first.updates == 3
    rest = train(cfg, resume=True)
    assert rest.updates == full.updates
    assert _same_params(full.algorithm, rest.algorithm)
    for name in ("metrics.csv", "updates.jsonl"):
        assert (full.out / name).read_bytes() == (rest.out / name).read_bytes(), name


def test_resume_with_pending_autoreset(tmp_path: Path) -> None:
    """The collector's replay restores an env whose episode just ended (its reset comes at the next step)."""
    from s3formal.rl.normalize import RunningNorm
    from s3formal.rl.vec import Collector, make_vec_env

    def policy(
        obs: torch.Tensor, *_: object
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        z = torch.zeros(obs.shape[0])
        return (obs[:, 2] > 0).long(), z, z, z  # push towards the pole: short but not instant episodes

    to_env = lambda a: a.numpy()  # noqa: E731
    ca = Collector(make_vec_env(CARTPOLE[0], 3), 7, RunningNorm(4))
    for _ in range(100):
        ca.collect(policy, to_env, 1)
        if ca.autoreset.any() and not ca.autoreset.all():
            break
    assert ca.autoreset.any()
    state = {k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in ca.state_dict().items()}
    cb = Collector(make_vec_env(CARTPOLE[0], 3), 7, RunningNorm(4))
    cb.norm.load_state_dict(ca.norm.state_dict())
    cb.load_state_dict(state)
    ba, bb = ca.collect(policy, to_env, 60), cb.collect(policy, to_env, 60)
    assert torch.equal(ba.raw_obs, bb.raw_obs) and torch.equal(ba.valid, bb.valid)
    assert not bool(ba.valid[0][torch.as_tensor(state["autoreset"])].any())


def test_autoreset_step_is_masked(tmp_path: Path) -> None:
    from s3formal.rl.normalize import RunningNorm
    from s3formal.rl.vec import Collector, make_vec_env

    def policy(
        obs: torch.Tensor, *_: object
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        z = torch.zeros(obs.shape[0])
        return torch.zeros(obs.shape[0], dtype=torch.long), z, z, z  # always push left: falls fast

    c = Collector(make_vec_env(CARTPOLE[0], 2), 0, RunningNorm(4))
    buf = c.collect(policy, lambda a: a.numpy(), 40)
    done = buf.terminated | buf.truncated
    assert done.any()
    assert torch.equal(buf.valid[1:], ~done[:-1]) and bool(buf.valid[0].all())
    assert float(buf.env_rewards[~buf.valid].abs().sum()) == 0.0
    t, i = (int(x) for x in torch.nonzero(buf.terminated)[0])
    final = buf.raw_obs[t + 1, i]  # the real final state of the episode
    assert abs(float(final[0])) > 2.4 or abs(float(final[2])) > 0.2094
    assert np.allclose(buf.raw_obs[t + 2, i].abs().max().item() <= 0.05, True)  # the reset observation


def test_bad_configs_name_the_field(tmp_path: Path) -> None:
    bad = [
        ({"gamma": 1.5}, "gamma"),
        ({"num_envs": 0}, "num_envs"),
        ({"method": "sac"}, "method"),
        ({"num_minibatches": 7}, "num_minibatches"),
        ({"constraint_reward": "linear"}, "constraint_reward"),
        ({"spec": str(tmp_path / "missing.s3")}, "spec"),
        ({"env_id": "s3formal/Nope-v0"}, "env_id"),
        ({"lr": -1.0}, "lr"),
        ({"spec": str(Path(GRID[1]).parent / "point_goal.s3")}, "spec"),  # the grid has no hazards
        ({"spec": CARTPOLE[1]}, "spec"),  # reads obs[3] of a 2-dimensional observation
        ({"device": "cuda"}, "device"),  # CPU only: refused, never accepted and ignored
        ({"device": "cuda:0"}, "device"),
        ({"preset": "fast"}, "preset"),
        ({"constraint_objective": "greedy"}, "constraint_objective"),
        ({"constraint_shift": 1.0}, "constraint_shift"),  # only the fixed objective reads it
        ({"ignore_env_reward": True}, "ignore_env_reward"),
        ({"satisfaction_target": 1.5}, "satisfaction_target"),
        ({"model_lr": 0.0}, "model_lr"),
        ({"model_max_grad_norm": -1.0}, "model_max_grad_norm"),
        ({"slow_reward_warning": -1.0}, "slow_reward_warning"),
    ]
    for i, (kw, field) in enumerate(bad):
        cfg = tiny(GRID, "system3", tmp_path / f"r{i}")
        for k, v in kw.items():
            setattr(cfg, k, v)
        with pytest.raises(ConfigError, match=f"^{field}:"):
            train(cfg)
    with pytest.raises(ConfigError, match="^foo:"):
        TrainConfig.from_dict({"foo": 1})
    r = tiny(GRID, "ppo", tmp_path / "twice", total_steps=100)
    train(r)
    with pytest.raises(ConfigError, match="^out:"):
        train(r)


def test_cli_train_and_resume(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from s3formal.cli.main import main

    out = str(tmp_path / "run")
    args = [
        "train",
        "--env",
        GRID[0],
        "--spec",
        GRID[1],
        "--method",
        "ppo-lag",
        "--steps",
        "200",
        "--out",
        out,
    ]
    small = [
        "--set",
        "num_envs=2",
        "--set",
        "num_steps=50",
        "--set",
        "update_epochs=1",
        "--set",
        "checkpoint_every=1",
    ]
    assert main([*args, *small]) == 0
    assert "trained ppo-lag for 200 steps" in capsys.readouterr().out
    assert main(["train", "--out", out, "--resume", "--steps", "300"]) == 0
    assert "continued ppo-lag from step 200 (update 2) to 300 steps (3 updates)" in capsys.readouterr().out
    assert main([*args[:-2], "--out", str(tmp_path / "bad"), "--set", "gamma=7"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("s3formal: error: gamma:") and "Traceback" not in err
    assert main(["train", "--out", str(tmp_path / "nothing"), "--resume"]) == 2
    assert "out:" in capsys.readouterr().err
    assert main(["train", "--out", out, "--resume", "--method", "ppo"]) == 2
    assert capsys.readouterr().err.startswith("s3formal: error: method:")


def test_resume_after_a_crash_cuts_the_logs_back(tmp_path: Path) -> None:
    """Rows written after the last checkpoint (a crash before the next one) are dropped and redone."""
    import shutil

    full = train(tiny(CARTPOLE, "ppo", tmp_path / "full", total_steps=500))
    cfg = tiny(CARTPOLE, "ppo", tmp_path / "cut", total_steps=500, checkpoint_every=2)
    train(cfg, stop_after=2)
    shutil.copy(tmp_path / "cut" / "checkpoint.pt", tmp_path / "at2.pt")
    train(cfg, resume=True, stop_after=3)  # logs update 3, then "crashes" before a checkpoint covers it
    shutil.copy(tmp_path / "at2.pt", tmp_path / "cut" / "checkpoint.pt")
    rest = train(cfg, resume=True)
    assert _same_params(full.algorithm, rest.algorithm)
    for name in ("metrics.csv", "updates.jsonl"):
        assert (full.out / name).read_bytes() == (rest.out / name).read_bytes(), name


@pytest.mark.parametrize("method", ["ppo-lag", "trpo-lag"])
def test_pid_multiplier_runs_and_resumes(method: str, tmp_path: Path) -> None:
    kw = {"lagrange": "pid", "cost_limit": 1.0, "checkpoint_every": 2, "total_steps": 500}
    full = train(tiny(CARTPOLE, method, tmp_path / "full", **kw))
    cfg = tiny(CARTPOLE, method, tmp_path / "cut", **kw)
    train(cfg, stop_after=2)
    rest = train(cfg, resume=True)
    assert _same_params(full.algorithm, rest.algorithm)
    lams = [
        json.loads(x)["train/lagrange_multiplier"]
        for x in (full.out / "updates.jsonl").read_text().splitlines()
    ]
    assert lams[-1] > 0.0  # the cost (about 1/3 of the steps) is far over the limit of 1


def test_callbacks_see_every_update_and_the_run_directory_has_one_reader(tmp_path: Path) -> None:
    """A callback passed to ``train`` is called once at the start, after every update (with the loop's
    counts and the update's episodes) and once at the end, after the built-in logs and the checkpoint; the
    run directory's files are what RunDir reads back."""
    from s3formal.rl.callbacks import Callback, Progress
    from s3formal.rl.rundir import RunDir

    seen: list[tuple[str, int, int, int]] = []

    class Spy(Callback):
        def on_start(self, run: Progress) -> None:
            seen.append(("start", run.update, run.global_step, run.metric_rows))

        def on_update(self, run: Progress, stats: dict[str, float], rows: list) -> None:  # type: ignore[type-arg]
            assert "loss/policy" in stats and run.update_rows == run.update  # JSONL written before us
            assert RunDir(run.run_dir.path).checkpoint.exists() == (run.update >= 2)  # checkpoint_every 2
            seen.append(("update", run.update, run.global_step, len(rows)))

        def on_end(self, run: Progress) -> None:
            seen.append(("end", run.update, run.global_step, run.metric_rows))

    cfg = tiny(CARTPOLE, "ppo", tmp_path / "run", total_steps=300, checkpoint_every=2)
    r = train(cfg, callbacks=[Spy()])
    assert [s[:3] for s in seen] == [
        ("start", 0, 0),
        ("update", 1, 100),
        ("update", 2, 200),
        ("update", 3, 300),
        ("end", 3, 300),
    ]
    assert sum(s[3] for s in seen if s[0] == "update") == len(r.episodes) == seen[-1][3]
    rd = RunDir(r.out)
    assert rd.meta()["config"]["method"] == "ppo" and rd.cost_source() == r.cost_source
    assert rd.load_checkpoint()["update"] == 3 and rd.can_resume()
    assert len(rd.metrics.read_text().splitlines()) == 1 + len(r.episodes)


def test_validating_configurations_imports_no_torch() -> None:
    """Resolving every trial of the shipped sweeps (what validating an experiment TOML does) needs no torch;
    the constraint reward modes named by the configuration are the reward's own."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from s3formal.experiments.config import load_experiment\n"
        "from s3formal.rl.config import TrainConfig, resolve\n"
        "for name in ('main_table', 'system3', 'system3_ablation'):\n"
        "    c = load_experiment(f'experiments/{name}.toml')\n"
        "    [resolve(TrainConfig.from_dict(t.config)) for t in c.trials('smoke')]\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    from s3formal.distance.reward import MODES
    from s3formal.rl.config import CONSTRAINT_REWARDS

    assert CONSTRAINT_REWARDS == MODES


def test_a_stop_request_ends_training_with_a_checkpoint(tmp_path: Path) -> None:
    """``stop`` is asked before each update: when it says yes (the CLI's first Ctrl-C), training ends after
    the update in progress with a checkpoint of it (between the periodic ones), and resumes from there."""
    asked = []

    def stop() -> bool:
        asked.append(1)
        return len(asked) > 3  # three updates, then stop

    cfg = tiny(CARTPOLE, "ppo", tmp_path / "run", total_steps=2000, checkpoint_every=100)
    r = train(cfg, stop=stop)
    assert r.stopped and r.updates == 3 and len(asked) == 4
    state = torch.load(r.out / "checkpoint.pt", weights_only=True)
    assert int(state["update"]) == 3
    again = train(cfg, resume=True)
    assert not again.stopped and again.start_update == 3 and again.updates == again.total_updates


def test_a_moved_run_loads_its_policy_from_its_portable_spec_path(tmp_path: Path) -> None:
    """config.json and the checkpoint both record the spec relative to the run, never as an absolute path of
    the machine that trained. A run moved with its spec (a committed sweep trial on another checkout) loads
    its policy, from config.json's path or, without config.json, from the checkpoint's own."""
    import shutil

    first = tmp_path / "first"
    (first / "specs").mkdir(parents=True)
    shutil.copy(Path(__file__).resolve().parents[2] / "specs" / "point1d.s3", first / "specs" / "point1d.s3")
    cfg = TrainConfig(
        env_id="s3formal/Point1D-v0",
        spec=str(first / "specs" / "point1d.s3"),
        method="ppo",
        num_envs=1,
        num_steps=16,
        total_steps=16,
        out=str(first / "run"),
    )
    train(cfg)
    moved = tmp_path / "moved"
    shutil.move(str(first), str(moved))
    algo, _ = load_policy(moved / "run")
    assert algo.spec is not None
    raw = torch.load(moved / "run" / "checkpoint.pt", weights_only=True)
    assert raw["config"]["spec"] == os.path.join("..", "specs", "point1d.s3")
    assert str(tmp_path) not in json.dumps(raw["config"]["spec"])
    (moved / "run" / "config.json").unlink()
    algo, _ = load_policy(moved / "run")
    assert algo.spec is not None
