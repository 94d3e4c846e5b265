"""``s3formal train``: what resume says and refuses, a moved run, the TOML field names, misspelt fields."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.cli.conftest import CP_SPEC, ROOT, SMALL, Cli, train_args


def test_resume_says_nothing_to_do_or_how_far_it_went(cli: Cli, tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert cli(*train_args("CartPole-v1", "ppo", run)).returncode == 0
    before = (run / "metrics.csv").read_text()
    r = cli("train", "--resume", "--out", str(run), "--steps", "100", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("s3formal: nothing to do: the run in")
    assert "has already trained 256 steps (2 updates)" in r.stdout and "1 updates" not in r.stdout
    assert (run / "metrics.csv").read_text() == before
    r = cli("train", "--resume", "--out", str(run), "--steps", "512", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "continued ppo from step 256 (update 2) to 512 steps (4 updates)" in r.stdout
    r = cli("train", "--resume", "--out", str(run), "--steps", "512", "--no-progress")
    assert "nothing to do" in r.stdout and "512 steps (4 updates)" in r.stdout


def test_resume_refuses_a_setting_that_differs(cli: Cli, tmp_path: Path) -> None:
    """A resumed run keeps its configuration: a flag or --set that differs from it is an error naming the
    field, and the run is left as it was; the same values are accepted."""
    run = tmp_path / "run"
    assert cli(*train_args("CartPole-v1", "ppo", run)).returncode == 0
    before = (run / "metrics.csv").read_text()
    changes = ((["--set", "lr=0.1"], "lr"), (["--cost", "spec"], "cost"), (["--seed", "3"], "seed"))
    for extra, field in changes:
        r = cli("train", "--resume", "--out", str(run), "--steps", "512", "--no-progress", *extra)
        assert r.returncode == 2, (extra, r.stdout)
        assert r.stderr.startswith(f"s3formal: error: {field}: the resumed run was trained with "), r.stderr
        assert "Traceback" not in r.stderr
    assert (run / "metrics.csv").read_text() == before
    r = cli("train", "--resume", "--out", str(run), "--steps", "384", "--set", "lr=0.0003", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "continued ppo from step 256 (update 2) to 384 steps (3 updates)" in r.stdout


def test_a_moved_run_resumes_with_its_spec_given(cli: Cli, tmp_path: Path) -> None:
    """config.json names the spec relative to the run: a run folder moved without its checkout cannot find
    it. Resume says so, takes --spec with the recorded text (and records its new path), and refuses
    another text."""
    (tmp_path / "specs").mkdir()
    spec = tmp_path / "specs" / "cp.s3"
    spec.write_text(CP_SPEC, encoding="utf-8")
    run = tmp_path / "runs" / "a"
    assert cli(*train_args("CartPole-v1", "ppo", run, f"--spec {spec}")).returncode == 0
    assert json.loads((run / "config.json").read_text())["config"]["spec"] == "../../specs/cp.s3"
    moved = tmp_path / "runs" / "deeper" / "a"
    moved.parent.mkdir()
    run.rename(moved)
    resume = ["train", "--resume", "--out", str(moved), "--steps", "384", "--no-progress"]
    r = cli(*resume)
    assert r.returncode == 2 and "is not there" in r.stderr and "pass --spec FILE" in r.stderr, r.stderr
    other = tmp_path / "other.s3"
    other.write_text(CP_SPEC.replace("0.05", "0.06"), encoding="utf-8")
    r = cli(*resume, "--spec", str(other))
    assert r.returncode == 2 and "is not the text the resumed run was trained with" in r.stderr, r.stderr
    copy = tmp_path / "copy.s3"
    copy.write_text(CP_SPEC, encoding="utf-8")
    r = cli(*resume, "--spec", str(copy))
    assert r.returncode == 0, r.stderr
    assert "continued ppo from step 256 (update 2) to 384 steps (3 updates)" in r.stdout
    assert json.loads((moved / "config.json").read_text())["config"]["spec"] == "../../../copy.s3"
    r = cli("train", "--resume", "--out", str(moved), "--steps", "512", "--no-progress")  # found now
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize(
    "fields", ['env = "CartPole-v1"\nsteps = 128', 'env_id = "CartPole-v1"\ntotal_steps = 128']
)
def test_toml_takes_the_flag_names_and_the_field_names(cli: Cli, tmp_path: Path, fields: str) -> None:
    cfg = tmp_path / "run.toml"
    cfg.write_text(f'[train]\n{fields}\nmethod = "a2c"\n', encoding="utf-8")
    r = cli("train", "--config", str(cfg), "--out", str(tmp_path / "run"), *SMALL)
    assert r.returncode == 0, r.stderr
    assert "trained a2c for 128 steps (1 update)" in r.stdout


def test_toml_with_both_spellings_that_differ_is_an_error(cli: Cli, tmp_path: Path) -> None:
    cfg = tmp_path / "run.toml"
    cfg.write_text('env = "CartPole-v1"\nenv_id = "Pendulum-v1"\nmethod = "ppo"\n', encoding="utf-8")
    r = cli("train", "--config", str(cfg), "--out", str(tmp_path / "run"))
    assert r.returncode == 2
    assert "env: 'CartPole-v1' and env_id = 'Pendulum-v1' name the same field" in r.stderr


def test_misspelt_field_gets_a_suggestion(cli: Cli, tmp_path: Path) -> None:
    r = cli(*train_args("CartPole-v1", "ppo", tmp_path / "run", "--set lookahed=model"))
    assert r.returncode == 2
    assert r.stderr.strip() == (
        "s3formal: error: lookahed: unknown configuration field; did you mean 'lookahead'?"
    )


def test_readme_cost_command_runs(cli: Cli, tmp_path: Path) -> None:
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    line = next(x for x in readme.splitlines() if x.startswith("s3formal train --env CartPole-v1 --spec"))
    assert "--cost spec" in line
    args = line.split()[1:]
    r = cli(*args, "--steps", "128", "--out", str(tmp_path / "run"), *SMALL)  # the last --steps/--out win
    assert r.returncode == 0, r.stderr
    assert "cost = spec" in r.stdout


def test_progress_lines_when_not_a_terminal(cli: Cli, tmp_path: Path) -> None:
    args = train_args("CartPole-v1", "ppo", tmp_path / "run", steps=640)
    args.remove("--no-progress")
    r = cli(*args, "--progress-every", "2")
    assert r.returncode == 0, r.stderr
    lines = [x for x in r.stderr.splitlines() if x.startswith("train: ")]
    assert [x.split()[2] for x in lines] == ["2/5", "4/5", "5/5"]  # every 2 updates, and the last
    assert lines[-1].startswith("train: update 5/5  step 640") and "\r" not in r.stderr


def test_ctrl_c_names_the_checkpoint_and_the_resume_command(tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys
    import time

    run = tmp_path / "run"
    args = train_args("CartPole-v1", "ppo", run, "--set checkpoint_every=1", steps=10**7)
    proc = subprocess.Popen(
        [sys.executable, "-m", "s3formal", *args], cwd=ROOT, stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 240  # only a guard against a hang: the test waits for a file
        while not (run / "checkpoint.pt").is_file() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert (run / "checkpoint.pt").is_file()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130
    assert f"s3formal: interrupted; the last checkpoint is {run / 'checkpoint.pt'} (update " in err
    assert f"resume with:\n    s3formal train --resume --out {run} --steps 10000000" in err
    assert "Traceback" not in err


def test_a_device_other_than_cpu_is_refused(cli: Cli, tmp_path: Path) -> None:
    """``--set device=cuda`` was accepted and ignored; now it is refused before anything is written, and
    ``device=cpu`` trains."""
    base = ["train", "--env", "s3formal/Point1D-v0", "--spec", "specs/point1d.s3", "--method", "ppo"]
    base += ["--steps", "128", *SMALL]
    p = cli(*base, "--set", "device=cuda", "--out", str(tmp_path / "gpu"))
    assert p.returncode != 0 and "device: training runs on the CPU only" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr and not (tmp_path / "gpu").exists()
    p = cli(*base, "--set", "device=cpu", "--out", str(tmp_path / "cpu"))
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "cpu" / "checkpoint.pt").exists()
