"""``s3formal plot``: markers for sparse curves, a legend per method, a title; mixed envs refused."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.pyplot as plt
import pytest

from s3formal.rl.evaluate import curve_figure
from tests.cli.conftest import Cli


def _fake_run(path: Path, env: str, method: str, rows: list[tuple[int, float, float]]) -> str:
    path.mkdir(parents=True)
    (path / "config.json").write_text(json.dumps({"config": {"env_id": env, "method": method}}))
    lines = ["step,episode_return,episode_cost,episode_length,satisfaction_rate"]
    lines += [f"{s},{r},{c},1,1.0" for s, r, c in rows]
    (path / "metrics.csv").write_text("\n".join(lines) + "\n")
    return str(path)


def test_one_step_episodes_get_markers_legend_and_title(tmp_path: Path) -> None:
    a = _fake_run(tmp_path / "a", "Env-v0", "ppo", [(8, 1.0, 0.0), (8, 2.0, 1.0)])  # all end at step 8
    b = _fake_run(tmp_path / "b", "Env-v0", "ppo", [(8, 3.0, 0.0)])
    c = _fake_run(tmp_path / "c", "Env-v0", "system3", [(4, 5.0, 0.0), (8, 6.0, 0.0)])
    fig = curve_figure([a, b, c])
    try:
        ret = fig.axes[0]
        lines = ret.get_lines()
        assert [line.get_marker() for line in lines] == ["o", "o"]  # visible though one point each
        legend = [t.get_text() for t in ret.get_legend().get_texts()]
        assert legend[0] == "ppo (2 runs)" and "system3: c" in legend
        assert fig._suptitle.get_text() == "Env-v0: ppo, system3, 3 runs"
        mean = lines[0].get_ydata()
        assert mean[-1] == pytest.approx(2.25)  # the mean over ppo's two runs: (1.5 + 3) / 2
    finally:
        plt.close(fig)


def test_runs_on_different_envs_are_refused(cli: Cli, tmp_path: Path) -> None:
    a = _fake_run(tmp_path / "a", "CartPole-v1", "ppo", [(8, 1.0, 0.0)])
    b = _fake_run(tmp_path / "b", "Pendulum-v1", "ppo", [(8, 1.0, 0.0)])
    r = cli("plot", a, b, "--out", str(tmp_path / "p.png"))
    assert r.returncode == 2
    assert r.stderr.strip() == (
        f"s3formal: error: plot: the runs are on different envs (CartPole-v1: {a}; Pendulum-v1: {b}); "
        "plot one env at a time"
    )
    ok = cli("plot", a, "--out", str(tmp_path / "p.png"))
    assert ok.returncode == 0 and (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"
