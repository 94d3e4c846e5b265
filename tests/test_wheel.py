"""The wheel: built from the checkout, installed into a fresh venv, used from outside the checkout.

The venv sees the machine's packages (``--system-site-packages``), so nothing is downloaded; the wheel is
installed without dependencies. The level and layout files must come from the installed package, not
from the checkout.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

_USE = """
import json, sys
import gymnasium as gym
import numpy as np
import s3formal, s3formal.envs
from s3formal.envs.data import envs_dir
env = gym.make("s3formal/PointGoal1-v0")
obs, info = env.reset(seed=0)
for _ in range(5):
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
grid = gym.make("s3formal/SlipperyGrid-v0")
g, _ = grid.reset(seed=0)
g2, *_ = grid.step(0)
print(json.dumps({"package": s3formal.__file__, "data": str(envs_dir()),
                  "world": int(np.asarray(obs).shape[0]), "grid": [len(g), len(g2)]}))
"""


def _builds_offline() -> bool:
    """Whether this interpreter can build the wheel without build isolation (no download): setuptools with
    its own ``bdist_wheel`` (70.1 and later) or with the ``wheel`` package."""
    if importlib.util.find_spec("setuptools") is None:
        return False
    if importlib.util.find_spec("wheel") is not None:
        return True
    import setuptools

    major, minor = (int(x) for x in setuptools.__version__.split(".")[:2])
    return (major, minor) >= (70, 1)


def _run(cmd: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, f"{cmd}\n{p.stdout}\n{p.stderr}"
    return p


@pytest.mark.skipif(shutil.which("git") is None, reason="the checkout is copied with git")
@pytest.mark.skipif(not _builds_offline(), reason="no setuptools that builds a wheel without downloads")
def test_wheel_installs_and_runs_outside_the_checkout(tmp_path: Path) -> None:
    import json

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "S3FORMAL_ENVS_DIR")}
    # Build from a copy of the files git knows (tracked, or untracked and not ignored): no build output
    # lands in the checkout.
    src = tmp_path / "src"
    src.mkdir()
    listing = ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"]
    names = subprocess.run(listing, cwd=ROOT, capture_output=True, check=True).stdout.decode()
    for name in names.split("\0"):
        if not name:
            continue
        target, origin = src / name, ROOT / name
        target.parent.mkdir(parents=True, exist_ok=True)
        if origin.is_symlink():
            target.symlink_to(os.readlink(origin))
        elif origin.is_file():
            shutil.copy2(origin, target)
    dist = tmp_path / "dist"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    _run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist), str(src)], tmp_path, env)
    (wheel,) = dist.glob("s3formal-*.whl")

    venv.EnvBuilder(system_site_packages=True, with_pip=False).create(tmp_path / "venv")
    py = str(tmp_path / "venv" / "bin" / "python")
    _run([*pip, "--python", py, "install", "--no-deps", "--no-index", "-q", str(wheel)], tmp_path, env)

    work = tmp_path / "work"
    work.mkdir()
    shutil.rmtree(src)  # nothing of the checkout is left to fall back on
    info = json.loads(_run([py, "-c", _USE], work, env).stdout)
    site = tmp_path / "venv"
    assert Path(info["package"]).is_relative_to(site), info
    assert Path(info["data"]).is_relative_to(site) and Path(info["data"], "world", "goal1.toml").is_file()
    assert info["world"] > 0 and info["grid"] == [2, 2]

    spec = work / "point_goal.s3"
    spec.write_text((ROOT / "specs" / "point_goal.s3").read_text())
    p = _run(
        [str(tmp_path / "venv" / "bin" / "s3formal"), "train", "--env", "s3formal/PointGoal1-v0",
         "--spec", str(spec), "--method", "ppo", "--steps", "64", "--out", str(work / "run"),
         "--set", "num_envs=1", "--set", "num_steps=32", "--set", "update_epochs=1"],
        work, env,
    )  # fmt: skip
    assert "trained ppo for 64 steps" in p.stdout, p.stdout
    assert (work / "run" / "config.json").is_file()
