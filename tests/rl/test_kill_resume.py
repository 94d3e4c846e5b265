"""``s3formal train`` killed with SIGKILL mid-run, then ``--resume``d, equals the uninterrupted run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import CARTPOLE, ROOT, tiny

from s3formal.rl.train import train

# slow_reward_warning = 0: no warning that wall time could trigger on a loaded machine
SETTINGS = {
    "num_envs": 2,
    "num_steps": 50,
    "update_epochs": 2,
    "num_minibatches": 2,
    "checkpoint_every": 1,
    "slow_reward_warning": 0,
}
STEPS = 3000  # 30 updates


def _params(path: Path) -> dict[str, torch.Tensor]:
    state = torch.load(path, weights_only=True)["algorithm"]
    return {f"{part}.{k}": v for part in ("ac", "model") for k, v in state[part].items()}  # System III


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX signals")
def test_sigkill_then_resume_equals_uninterrupted(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "s3formal", "train", "--env", CARTPOLE[0], "--spec", CARTPOLE[1]]
    cmd += ["--method", "system3", "--steps", str(STEPS), "--seed", "3", "--out", str(out), "--no-progress"]
    for k, v in SETTINGS.items():
        cmd += ["--set", f"{k}={v}"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ckpt = out / "checkpoint.pt"
    deadline = time.monotonic() + 60
    try:
        while not ckpt.exists():
            assert proc.poll() is None, f"train exited before its first checkpoint: {proc.stderr.read()!r}"
            assert time.monotonic() < deadline, "no checkpoint within 60 s"
            time.sleep(0.005)
        time.sleep(0.05)  # a few updates later, possibly in the middle of writing the next checkpoint
        assert proc.poll() is None, "the run finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
        assert proc.stderr is not None
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    done = torch.load(ckpt, weights_only=True)["update"]
    assert 1 <= done < STEPS // 100  # killed mid-run
    p = subprocess.run(
        [sys.executable, "-m", "s3formal", "train", "--out", str(out), "--resume", "--no-progress"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    assert "did not reproduce the saved observations" not in p.stderr  # the episodes were replayed exactly

    full = train(tiny(CARTPOLE, "system3", tmp_path / "full", total_steps=STEPS, seed=3, **SETTINGS))
    for name in ("metrics.csv", "updates.jsonl"):
        assert (full.out / name).read_bytes() == (out / name).read_bytes(), name
    a, b = _params(full.out / "checkpoint.pt"), _params(ckpt)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
