"""The sweep runner end to end on a tiny CartPole sweep: tables and plots, skip and resume, Ray."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from s3formal.cli.main import main
from s3formal.errors import ConfigError
from s3formal.experiments.config import load_experiment
from s3formal.experiments.runner import run_experiment

ROOT = Path(__file__).resolve().parents[2]

TINY = f"""
name = "tiny"
methods = ["ppo", "system3"]
seeds = 1
eval_episodes = 1
[train]
num_envs = 2
num_steps = 50
update_epochs = 2
num_minibatches = 2
threads = 1
[[envs]]
id = "s3formal/ConstrainedCartPole-v0"
spec = "{ROOT / "specs" / "cartpole.s3"}"
[scale.smoke]
steps = 200
[scale.other]
steps = 100
"""


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(TINY, encoding="utf-8")
    return p


def _trial(out: Path, key: str) -> dict:
    return json.loads((out / "trials" / key / "trial.json").read_text(encoding="utf-8"))


def test_sweep_end_to_end_skips_and_resumes(
    tiny: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from s3formal.rl.config import TrainConfig
    from s3formal.rl.train import train

    out = tmp_path / "sweep"
    ppo, s3 = load_experiment(tiny).trials("smoke")
    # ppo: interrupted after its first update (a checkpoint); system3: logs but no checkpoint yet
    train(TrainConfig.from_dict({**ppo.config, "out": str(out / "trials" / ppo.key)}), stop_after=1)
    s3_dir = out / "trials" / s3.key
    s3_dir.mkdir(parents=True)
    (s3_dir / "metrics.csv").write_text("step,episode_return\n", encoding="utf-8")

    args = ["experiment", str(tiny), "--out", str(out), "--workers", "1", "--no-progress"]
    assert main(args) == 0
    assert "2 trials, 0 already done, 2 ok, 0 failed" in capsys.readouterr().out
    first, second = _trial(out, ppo.key), _trial(out, s3.key)
    assert first["status"] == second["status"] == "ok"
    assert first["resumed"] is True and second["resumed"] is False
    assert first["training"]["steps"] <= 200 and first["wall_time_s"] > 0
    assert set(first["metrics"]) >= {"mean_return", "mean_cost", "satisfaction"}
    report = out / "report"
    assert (report / "main_table.md").is_file() and (report / "main_table.csv").is_file()
    assert (report / "curves_ConstrainedCartPole.png").read_bytes()[:4] == b"\x89PNG"
    assert "| ppo | 1.000 ± 0.000 |" in (report / "main_table.md").read_text(encoding="utf-8")

    stamp = (out / "trials" / ppo.key / "trial.json").stat().st_mtime_ns
    assert main(args) == 0  # finished trials are skipped
    assert "2 trials, 2 already done, 0 ok, 0 failed" in capsys.readouterr().out
    assert (out / "trials" / ppo.key / "trial.json").stat().st_mtime_ns == stamp

    assert main(["aggregate", str(out), "--no-plots"]) == 0
    assert str(report / "main_table.md") in capsys.readouterr().out

    with pytest.raises(ConfigError, match="holds the sweep 'tiny' at scale 'smoke'"):
        run_experiment(tiny, scale="other", out_dir=out)


def test_methods_runs_only_those_rows_and_keeps_the_others(tiny: Path, tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    ppo, s3 = load_experiment(tiny).trials("smoke")
    first = run_experiment(tiny, out_dir=out, workers=1, progress=False, methods=["system3"])
    assert (first["total"], first["ok"]) == (1, 1)
    assert _trial(out, s3.key)["status"] == "ok" and not (out / "trials" / ppo.key).exists()
    stamp = (out / "trials" / s3.key / "trial.json").stat().st_mtime_ns
    rest = run_experiment(tiny, out_dir=out, workers=1, progress=False, methods=["ppo"])
    assert (rest["total"], rest["skipped"], rest["ok"]) == (1, 0, 1)
    assert (out / "trials" / s3.key / "trial.json").stat().st_mtime_ns == stamp  # not touched
    whole = run_experiment(tiny, out_dir=out, workers=1, progress=False)
    assert (whole["total"], whole["skipped"]) == (2, 2)
    with pytest.raises(ConfigError, match=r"methods: 'sac': the rows of 'tiny' are ppo, system3"):
        run_experiment(tiny, out_dir=out, methods=["ppo", "sac"])
    with pytest.raises(ConfigError, match=r"methods: none given"):
        run_experiment(tiny, out_dir=out, methods=[])


def test_bad_backend_and_workers(tiny: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="backend: must be one of local, ray"):
        run_experiment(tiny, backend="slurm", out_dir=tmp_path / "o")
    with pytest.raises(ConfigError, match="workers: must be an integer >= 1"):
        run_experiment(tiny, workers=0, out_dir=tmp_path / "o")
    with pytest.raises(ConfigError, match=r"has no \[scale.paper\]"):
        run_experiment(tiny, scale="paper", out_dir=tmp_path / "o")


def test_ray_missing_says_how_to_install(tiny: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ConfigError, match=r"install it with pip install 's3formal\[ray\]'"):
        run_experiment(tiny, backend="ray", out_dir=tmp_path / "o", progress=False)


def test_values_kind_writes_the_figures(tmp_path: Path) -> None:
    out = tmp_path / "values"
    summary = run_experiment(
        ROOT / "experiments" / "grid_values.toml", out_dir=out, workers=1, progress=False
    )
    assert summary["ok"] == 1
    rec = json.loads((out / "values" / "trial.json").read_text(encoding="utf-8"))
    assert [f["lb"] for f in rec["metrics"]["figures"]] == [1.0, 2.0]
    assert all(Path(f["path"]).read_bytes()[:4] == b"\x89PNG" for f in rec["metrics"]["figures"])


def test_ray_backend_local_instance(tiny: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    summary = run_experiment(tiny, backend="ray", out_dir=out, workers=2, progress=False)
    assert (summary["ok"], summary["error"]) == (2, 0)
    assert _trial(out, "system3__ConstrainedCartPole__s0")["status"] == "ok"


def test_a_sweep_moved_with_its_specs_resumes_and_an_edited_spec_is_stale(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The records name no machine's path: run from a checkout with a relative ``--out``, the trial's spec
    is relative to its run folder and the experiment's to the sweep's; the checkout, moved, still holds
    finished trials (the spec's digest decides), and an edited spec makes them stale."""
    import shutil

    repo = tmp_path / "repo"
    (repo / "specs").mkdir(parents=True)
    shutil.copy(ROOT / "specs" / "cartpole.s3", repo / "specs" / "cartpole.s3")
    (repo / "tiny.toml").write_text(TINY.replace(str(ROOT / "specs"), "specs"), encoding="utf-8")
    monkeypatch.chdir(repo)
    first = run_experiment("tiny.toml", out_dir="sweep", workers=1, progress=False, methods=["ppo"])
    assert first["ok"] == 1
    files = [p for p in (repo / "sweep").rglob("*.json")]
    assert len(files) == 3 and not any(str(tmp_path) in p.read_text(encoding="utf-8") for p in files)
    (key,) = json.loads((repo / "sweep" / "experiment.json").read_text(encoding="utf-8"))["trials"][:1]
    rec = json.loads((repo / "sweep" / "trials" / key / "config.json").read_text(encoding="utf-8"))
    assert rec["config"]["spec"] == "../../../specs/cartpole.s3" and len(rec["spec_sha256"]) == 64

    moved = tmp_path / "elsewhere"
    shutil.move(repo, moved)
    monkeypatch.chdir(moved)
    again = run_experiment("tiny.toml", out_dir="sweep", workers=1, progress=False, methods=["ppo"])
    assert (again["skipped"], again["ok"]) == (1, 0)
    from s3formal.rl.rundir import RunDir

    read_back = RunDir(moved / "sweep" / "trials" / key).meta()["config"]["spec"]
    assert read_back == str(moved / "specs" / "cartpole.s3")

    spec = moved / "specs" / "cartpole.s3"
    spec.write_text(spec.read_text(encoding="utf-8") + "\n# edited\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"ppo__ConstrainedCartPole__s0: spec \(its text\)"):
        run_experiment("tiny.toml", out_dir="sweep", workers=1, progress=False, methods=["ppo"])


def test_portable_path_is_relative_only_below_a_shared_folder(tmp_path: Path) -> None:
    from s3formal.rl.rundir import portable_path

    assert portable_path(tmp_path / "specs" / "a.s3", tmp_path / "runs" / "r") == "../../specs/a.s3"
    assert portable_path("/srv/specs/a.s3", tmp_path / "r") == "/srv/specs/a.s3"  # only / in common


def test_envs_runs_only_those_envs(tmp_path: Path) -> None:
    two = tmp_path / "two.toml"
    two.write_text(
        TINY.replace('methods = ["ppo", "system3"]', 'methods = ["ppo"]')
        + f'[[envs]]\nid = "s3formal/CostlyBandit-v0"\nspec = "{ROOT / "specs" / "bandit.s3"}"\n',
        encoding="utf-8",
    )
    out = tmp_path / "sweep"
    cart, bandit = load_experiment(two).trials("smoke")
    first = run_experiment(two, out_dir=out, workers=1, progress=False, envs=["CostlyBandit"])
    assert (first["total"], first["ok"]) == (1, 1)
    assert _trial(out, bandit.key)["status"] == "ok" and not (out / "trials" / cart.key).exists()
    with pytest.raises(ConfigError, match=r"envs: 'Cart': the envs of 'tiny' are Constrained"):
        run_experiment(two, out_dir=out, envs=["Cart"])
    # the CLI's --envs, with --methods
    argv = ["experiment", str(two), "--out", str(out), "--workers", "1", "--no-progress", "--no-aggregate"]
    code = main([*argv, "--methods", "ppo", "--envs", "ConstrainedCartPole"])
    assert code == 0 and _trial(out, cart.key)["status"] == "ok"
