"""End-to-end tests of the command line: ``python -m s3formal ...`` in a subprocess, as a user runs it."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CP_SPEC = "spec cp\nstate x = obs[0] in [-4.8, 4.8]\nconstraint centre : abs(x) <= 0.05\n"
# a tiny run: 2 envs x 64 steps per update, one epoch
SMALL = ["--set", "num_envs=2", "--set", "num_steps=64", "--set", "update_epochs=1", "--no-progress"]

Cli = Callable[..., subprocess.CompletedProcess[str]]


@pytest.fixture
def cli() -> Cli:
    """``cli(*args, input=None, env=None)``: run ``python -m s3formal ARGS`` from the repository root,
    output not a terminal; the completed process (``returncode``, ``stdout``, ``stderr``)."""

    def run(*args: str, input: str | None = None, env: dict[str, str] | None = None, timeout: float = 300):
        return subprocess.run(
            [sys.executable, "-m", "s3formal", *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            input=input,
            env={**os.environ, **(env or {})},
            timeout=timeout,
        )

    return run


@pytest.fixture
def cp_spec(tmp_path: Path) -> str:
    """A spec for gymnasium's CartPole-v1 (which reports no cost): the cart within 0.05 of the centre."""
    p = tmp_path / "cp.s3"
    p.write_text(CP_SPEC, encoding="utf-8")
    return str(p)


def train_args(env: str, method: str, out: Path, extra: str = "", steps: int = 256) -> list[str]:
    """The arguments of a tiny ``s3formal train`` run; ``extra``: more arguments, split on spaces."""
    return ["train", "--env", env, "--method", method, "--steps", str(steps), "--out", str(out),
            *extra.split(), *SMALL]  # fmt: skip
