"""The minimal wrong answers found by differential testing (issue 16), each with its right answer."""

from __future__ import annotations

import math

import pytest
import torch

from s3formal import parse_spec
from s3formal.distance.core import DistanceEvaluator

F64 = torch.float64


def run(text: str, obs: list[list[float]], objects: dict[str, object] | None = None):  # type: ignore[no-untyped-def]
    de = DistanceEvaluator(parse_spec(text))
    t = torch.tensor(obs, dtype=F64)
    return de.distance(t, objects or {}), de.compiled.evaluate(t, objects or {})


# -- A: a NaN behind an index of a compound vector expression --------------------------------------------


@pytest.mark.parametrize(
    ("text", "obs", "objects"),
    [
        ("state p = obs[0:2]\nconstraint c : (2 * p)[1] <= 1", [[math.nan, 0.0]], {}),
        ("state g = obs[0:2]\nconstraint c : ([1, 1] + g)[0] <= 5", [[0.0, math.nan]], {}),
        (
            "objects hs : vec2[*]\nstate x = obs[0]\nconstraint c : forall h in hs: (2 * h)[0] <= 5",
            [[0.0]],
            {"hs": [[0.0, math.nan]]},
        ),
        ("state p = obs[0:2]\nconstraint c : [p[0], 1][1] <= 5", [[math.nan, 0.0]], {}),
    ],
)
def test_nan_behind_an_index_is_read(text: str, obs: list[list[float]], objects: dict[str, object]) -> None:
    d, ev = run(text, obs, objects)
    assert ev.holds.tolist() == [False] and ev.margin.tolist() == [-math.inf]
    assert d.distance.tolist() == [math.inf] and d.holds.tolist() == [False]
    # the state without the NaN is fine
    clean = [[0.0 if math.isnan(v) else v for v in row] for row in obs]
    objs = {k: [[0.0 if math.isnan(v) else v for v in e] for e in vs] for k, vs in objects.items()}  # type: ignore[attr-defined]
    _, ev2 = run(text, clean, objs)
    assert ev2.holds.tolist() == [True]
