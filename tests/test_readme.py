"""The README's code blocks, executed: a reader who copies them gets what they promise.

Every fenced block carries its language: ``s3`` blocks must parse and pass ``s3formal check``; ``python``
blocks run in a fresh interpreter from the repository root; ``sh`` blocks run line by line, in order, in a
scratch directory that sees the repository's ``specs/``, ``experiments/`` and ``tests/`` (runs land there,
not in the checkout). Two lines are checked against ``.ci/run`` instead of being run (the install, and the
test command, which would run this test again): CI must run exactly what the README says. Training budgets
are cut to a few hundred steps (``--steps``) and test episodes to one (``--episodes``): the suite checks
that the commands work, not what they learn. The one sweep command (``s3formal experiment``) runs in the
slow suite, at a scale added for it.
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest

from s3formal.lang.resolve import parse_spec

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
BLOCKS = [(m.group(1), m.group(2)) for m in re.finditer(r"^```(\S*)\n(.*?)^```", README, re.S | re.M)]
CI = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
STEPS = "256"


def _commands(lang: str) -> list[str]:
    """The shell lines of the blocks of ``lang``, continuations joined, comments and blanks dropped."""
    out: list[str] = []
    for lg, body in BLOCKS:
        if lg != lang:
            continue
        for line in body.replace("\\\n", " ").splitlines():
            line = re.sub(r"\s+#.*$", "", line).strip()
            if line and not line.startswith("#"):
                out.append(line)
    return out


def test_every_block_says_its_language() -> None:
    assert BLOCKS and all(lang in ("s3", "sh", "python") for lang, _ in BLOCKS), [b[0] for b in BLOCKS]


def test_spec_blocks_parse_and_check(tmp_path: Path) -> None:
    specs = [body for lang, body in BLOCKS if lang == "s3"]
    assert specs
    for i, text in enumerate(specs):
        parse_spec(text, f"README-{i}.s3")
        path = tmp_path / f"readme{i}.s3"
        path.write_text(text, encoding="utf-8")
        p = subprocess.run(
            [sys.executable, "-m", "s3formal", "check", str(path), "--format", "json"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert p.returncode == 0, p.stdout + p.stderr
        json.loads(p.stdout)


def test_python_blocks_run() -> None:
    code = [body for lang, body in BLOCKS if lang == "python"]
    assert code
    for body in code:
        p = subprocess.run(
            [sys.executable, "-c", body], cwd=ROOT, capture_output=True, text=True, timeout=300
        )
        assert p.returncode == 0, p.stderr


def test_install_and_test_commands_are_what_ci_runs() -> None:
    cmds = _commands("sh")
    install = [c for c in cmds if c.startswith("python -m pip install")]
    tests = [c for c in cmds if c.startswith("python -m pytest")]
    assert len(install) == 1 and len(tests) == 1, cmds
    ci_lines = [ln.strip() for ln in CI.splitlines()]
    quiet = " --quiet --disable-pip-version-check"
    assert any(ln.replace(quiet, "") == install[0] for ln in ci_lines), (install, ci_lines)
    assert tests[0] in ci_lines, (tests, ci_lines)


def _scratch(tmp: Path) -> Path:
    for name in ("specs", "experiments", "tests"):
        (tmp / name).symlink_to(ROOT / name)
    return tmp


def _run(line: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    argv = shlex.split(line)
    assert argv[0] == "s3formal", line
    if argv[1] == "train" and "--steps" in argv:
        argv[argv.index("--steps") + 1] = STEPS
    if argv[1] == "evaluate" and "--episodes" in argv:
        argv[argv.index("--episodes") + 1] = "1"
    return subprocess.run(
        [sys.executable, "-m", "s3formal", *argv[1:]],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
        env={**__import__("os").environ, "PYTHONPATH": str(ROOT)},
    )


def test_shell_commands_run(tmp_path: Path) -> None:
    cwd = _scratch(tmp_path)
    ran = 0
    for line in _commands("sh"):
        if line.startswith("python -m pip") or line.startswith("python -m pytest"):
            continue  # checked against .ci/run above
        if line.startswith("s3formal experiment"):
            continue  # test_sweep_command_runs (slow)
        t0 = time.monotonic()
        p = _run(line, cwd)
        print(f"{time.monotonic() - t0:6.1f} s  {line}")
        assert p.returncode == 0, (line, p.stdout[-2000:], p.stderr[-2000:])
        ran += 1
    assert ran >= 6


@pytest.mark.slow
def test_sweep_command_runs(tmp_path: Path) -> None:
    """The README's sweep, at a scale of 64 steps, one seed and one test episode per trial."""
    cwd = _scratch(tmp_path)
    lines = [ln for ln in _commands("sh") if ln.startswith("s3formal experiment")]
    assert lines
    for line in lines:
        argv = shlex.split(line)
        config = Path(argv[2])
        local = tmp_path / config.name
        local.write_text(
            (ROOT / config).read_text(encoding="utf-8") + "\n[scale.readme]\nsteps = 64\nepisodes = 1\n"
            "seeds = [0]\n",
            encoding="utf-8",
        )
        argv[2] = str(local)
        argv[argv.index("--scale") + 1] = "readme"
        p = _run(shlex.join(argv), cwd)
        assert p.returncode == 0, (line, p.stderr[-2000:])
