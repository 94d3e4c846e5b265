"""Listing: ``s3formal envs``, ``train --help-fields``, help texts and eval's exit codes."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import torch

from s3formal.rl.config import TrainConfig
from s3formal.rl.fields import FIELD_HELP
from tests.cli.conftest import ROOT, Cli


def test_envs_lists_ids_spaces_and_specs_that_fit(cli: Cli) -> None:
    import gymnasium as gym

    from s3formal import load_spec
    from s3formal.eval.evaluator import CompiledSpec
    from s3formal.rl.constraint import stack_objects

    r = cli("envs", "--format", "json")
    assert r.returncode == 0, r.stderr
    rows = {row["id"]: row for row in json.loads(r.stdout)}
    assert rows["s3formal/SlipperyGrid-v0"]["spec"] == "specs/slippery_grid.s3"
    assert rows["s3formal/PointGoal1-v0"]["observation"].startswith("Box(")
    assert rows["s3formal/ConstrainedCartPole-v0"]["action"] == "Discrete(2)"
    assert len(rows) == len([i for i in gym.registry if i.startswith("s3formal/")])
    for env_id, row in rows.items():  # every spec listed reads what its env gives
        if row["spec"] is None:
            continue
        cs = CompiledSpec(load_spec(ROOT / row["spec"]))
        env = gym.make(env_id)
        obs, info = env.reset(seed=0)
        env.close()
        objects = {k: np.asarray(v)[None] for k, v in info.get("objects", {}).items()}
        cs.evaluate(torch.as_tensor(np.asarray(obs, dtype=np.float64))[None], stack_objects(cs, [objects]))
    text = cli("envs").stdout
    assert "s3formal/SlipperyGrid-v0" in text and f"{len(rows)} ids" in text


def test_help_fields_lists_every_field_with_its_default(cli: Cli) -> None:
    names = [f.name for f in dataclasses.fields(TrainConfig)]
    assert set(FIELD_HELP) == set(names)  # a new field needs its meaning here
    r = cli("train", "--help-fields")  # no --out needed
    assert r.returncode == 0, r.stderr
    for name in names:
        assert f"\n{name}" in r.stdout, name
    assert "default: 'auto'" in r.stdout and "by method: ppo 0.0003" in r.stdout
    assert "total_steps (or steps)" in r.stdout


def test_help_texts_and_eval_exit_codes(cli: Cli) -> None:
    ev = cli("eval", "--help").stdout
    assert "--dtype {float64,float32}" in ev and "the float type of the evaluation" in ev
    assert "exit status:\n  0  every line was evaluated" in ev and "  2  the spec could not be read" in ev
    pr = cli("print", "--help").stdout
    assert "the .s3 spec file" in pr
