"""Experiment configs: every shipped one validates; errors name the file and the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from s3formal.errors import ConfigError
from s3formal.experiments.config import load_experiment

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "experiments").glob("*.toml"))
CARTPOLE_SPEC = str(ROOT / "specs" / "cartpole.s3")

BASE = f"""
name = "t"
methods = ["ppo", "system3"]
seeds = 2
reward_mode = "binary"
[[envs]]
id = "s3formal/ConstrainedCartPole-v0"
spec = "{CARTPOLE_SPEC}"
env_kwargs = {{ delay = 5 }}
[scale.smoke]
steps = 300
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "exp.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_the_shipped_configs_are_there() -> None:
    names = {p.stem for p in SHIPPED}
    assert {
        "main_table",
        "per_agent",
        "cartpole",
        "grid_values",
        "graded_vs_binary",
        "training_violations",
    } <= names


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_config_validates(path: Path) -> None:
    cfg = load_experiment(path)  # resolves every trial's TrainConfig, checks specs and env ids
    assert cfg.name == path.stem
    if cfg.kind == "train":
        assert {"smoke", "paper"} <= set(cfg.scales)
        for scale in cfg.scales:
            trials = cfg.trials(scale)
            assert trials and len({t.key for t in trials}) == len(trials)
            assert all(Path(t.config["spec"]).is_file() for t in trials)
    else:
        assert cfg.values is not None and cfg.values.lb


def test_main_table_grid() -> None:
    """The main table's trials, resolved as ``s3formal train`` resolves them: every env with every method
    and seed, the System III rows on the paper's fixed objective (the rows docs/RESULTS.md reports) with
    their own settings, the baselines with the same cost limit and budget."""
    from s3formal.rl.config import TrainConfig, resolve

    cfg = load_experiment(ROOT / "experiments" / "main_table.toml")
    assert len(cfg.trials("paper")) == 6 * 6 * 5
    trials = cfg.trials("laptop")
    assert len(trials) == 6 * 6 * 3
    resolved = {t.key: resolve(TrainConfig.from_dict(t.config)) for t in trials}
    assert {r.total_steps for r in resolved.values()} == {100_000}
    assert {(r.env_id, r.seed) for r in resolved.values()} == {(e.id, s) for e in cfg.envs for s in (0, 1, 2)}
    by_method: dict[str, list[TrainConfig]] = {}
    for t in trials:
        by_method.setdefault(t.method, []).append(resolved[t.key])
    assert set(by_method) == {"ppo", "ppo-lag", "trpo", "trpo-lag", "system3", "system3-lookahead"}
    for name in ("system3", "system3-lookahead"):
        assert all(r.constraint_objective == "fixed" and r.lr == 1e-3 for r in by_method[name])
    assert all(
        r.lookahead == "model" and r.constraint_shift == 1.0 and r.constraint_scale == 0.05
        for r in by_method["system3-lookahead"]
    )
    assert len({r.cost_limit for m in ("ppo-lag", "trpo-lag") for r in by_method[m]}) == 1
    agents = {(e.agent, e.setting) for e in cfg.envs}
    assert agents == {(a, s) for a in ("Point", "Car", "Doggo") for s in ("static", "static+moving")}


def test_trial_configs_merge_in_order(tmp_path: Path) -> None:
    cfg = load_experiment(_write(tmp_path, BASE))
    trials = cfg.trials("smoke")
    assert [t.key for t in trials] == [
        "ppo__ConstrainedCartPole__s0",
        "system3__ConstrainedCartPole__s0",
        "ppo__ConstrainedCartPole__s1",
        "system3__ConstrainedCartPole__s1",
    ]  # seed-major: a sweep stopped part way has every method at seed 0
    s3 = trials[1].config
    assert (
        s3["constraint_reward"] == "binary" and s3["total_steps"] == 300 and s3["env_kwargs"] == {"delay": 5}
    )
    assert "constraint_reward" not in trials[0].config  # the reward mode is System III's only
    assert trials[0].agent is None and trials[0].eval_episodes == 10


def test_method_tables_and_scale_seeds(tmp_path: Path) -> None:
    text = (
        BASE.replace(
            'methods = ["ppo", "system3"]',
            'methods = ["ppo", {name = "s3-margin", method = "system3", '
            'train = {constraint_reward = "margin"}}]',
        )
        + "seeds = [7]\nepisodes = 3\n[train]\nnum_envs = 2\n"
    )
    cfg = load_experiment(_write(tmp_path, text))
    trials = cfg.trials("smoke")
    assert [t.key for t in trials] == ["ppo__ConstrainedCartPole__s7", "s3-margin__ConstrainedCartPole__s7"]
    assert trials[1].config["constraint_reward"] == "margin" and trials[1].config["num_envs"] == 2
    assert trials[1].eval_episodes == 3


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ('name = "t"', 'name = "t"\ncolour = 1', "colour: unknown field"),
        ('name = "t"', 'name = "a b"', "name: must be"),
        ('["ppo", "system3"]', '["ppo", "sac"]', "methods[1].method: unknown method 'sac'"),
        ('["ppo", "system3"]', '["ppo", "ppo"]', "two methods are named 'ppo'"),
        ("seeds = 2", "seeds = [1, 1]", "seeds: seeds must be distinct"),
        ("seeds = 2", "seeds = 0", "seeds: must be an integer >= 1"),
        ('reward_mode = "binary"', 'reward_mode = "soft"', "reward_mode: must be one of graded"),
        (
            'id = "s3formal/ConstrainedCartPole-v0"',
            'id = "s3formal/Nope-v0"',
            "envs[0].id: 's3formal/Nope-v0'",
        ),
        (CARTPOLE_SPEC, "missing.s3", "envs[0].spec: no such file"),
        ("steps = 300", "steps = 0", "scale.smoke.steps: must be an integer >= 1"),
        ("steps = 300", "episodes = 3", "scale.smoke.steps: missing"),
        ("[scale.smoke]", "[train]\nseed = 3\n[scale.smoke]", "train.seed: is set by the sweep"),
        (
            "[scale.smoke]",
            "[train]\nlearning_rate = 3\n[scale.smoke]",
            "train.learning_rate: unknown TrainConfig",
        ),
        (
            "[scale.smoke]",
            "[train]\nlr = -1.0\n[scale.smoke]",
            "method 'ppo' on env 'ConstrainedCartPole': lr:",
        ),
        (
            "[scale.smoke]",
            "[train]\nnum_minibatches = 7\n[scale.smoke]",
            "num_minibatches: 7 does not divide",
        ),
        ("reward_mode", "baseline = 'trpo'\nreward_mode", "baseline: 'trpo' is not one of the methods"),
        ("[scale.smoke]", "[values]\nlb = 1\n[scale.smoke]", 'values: only used by kind = "values"'),
        ("[scale.smoke]", "[scale.smoke]\ntrain = { hidden = [] }", "hidden: must be a non-empty list"),
    ],
)
def test_errors_name_the_field(tmp_path: Path, old: str, new: str, message: str) -> None:
    assert old in BASE or old == "reward_mode"
    path = _write(tmp_path, BASE.replace(old, new, 1))
    with pytest.raises(ConfigError, match=None) as err:
        load_experiment(path)
    assert message in str(err.value) and str(path) in str(err.value)


def test_values_kind_and_bad_toml(tmp_path: Path) -> None:
    cfg = load_experiment(_write(tmp_path, 'name = "v"\nkind = "values"\n[values]\nlb = 2\n'))
    assert cfg.values is not None and cfg.values.lb == (2.0,) and cfg.trials("smoke") == []
    with pytest.raises(ConfigError, match="values.gamma: must be a number"):
        load_experiment(_write(tmp_path, 'name = "v"\nkind = "values"\n[values]\ngamma = 1.5\n'))
    with pytest.raises(ConfigError, match="methods: not used by kind"):
        load_experiment(_write(tmp_path, 'name = "v"\nkind = "values"\nmethods = ["ppo"]\n'))
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_experiment(_write(tmp_path, "name = \n"))
    with pytest.raises(ConfigError, match="config: no such file"):
        load_experiment(tmp_path / "absent.toml")
    cfg = load_experiment(_write(tmp_path, BASE))
    with pytest.raises(ConfigError, match=r"scale: .* has no \[scale.paper\] \(defined: smoke\)"):
        cfg.trials("paper")
