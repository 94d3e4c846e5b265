"""Randomized differential test of ``dist`` against the independent reference (tests/distance/reference.py).

For each random small spec and state:

* a satisfied state has distance 0, and a NaN read gives ``inf`` (never 'satisfied');
* a distance marked exact is never above a sampled (and refined) satisfying point, and Z3 finds no
  satisfying state closer than ``d - tol`` (``tol = 1e-9 (1 + d)``);
* no distance, exact or not, is below the infimum: Z3 finds a satisfying state within ``d + tol``;
* ``inf`` marked exact means no satisfying state at all (Z3).

Z3 answers ``unknown`` on some nonlinear cases; those checks are skipped (and counted).
"""

from __future__ import annotations

import math

import pytest
import torch

from s3formal import parse_spec
from s3formal.distance.core import DistanceEvaluator
from s3formal.errors import SolverError
from tests.distance.reference import F64, SpecGen, mentioned_cols, sampled_upper_bound, within

TOL = 1e-9


def check_case(seed: int, stats: dict[str, int]) -> None:
    case = SpecGen(seed).case()
    spec = parse_spec(case.text)
    de = DistanceEvaluator(spec)
    obs = torch.tensor(case.states, dtype=F64)
    r = de.distance(obs, case.objects)
    holds = de.compiled.holds(obs, case.objects)
    where = f"seed {seed}:\n{case.text}objects {case.objects}"
    for i, state in enumerate(case.states):
        d, exact = float(r.distance[i]), bool(r.exact[i])
        tag = f"{where}\nstate {state}: distance {d} exact {exact}"
        assert d >= 0, tag
        reads_nan = any(math.isnan(state[k]) for k in mentioned_cols(spec)) or (
            "hs" in spec.constraints[0].sets and any(math.isnan(v) for e in case.objects["hs"] for v in e)  # type: ignore[attr-defined]
        )
        if reads_nan:
            if not bool(holds[i]):
                assert d == math.inf, tag
            continue
        if bool(holds[i]):
            assert d == 0.0, tag
            continue
        stats["violated"] += 1
        tol = TOL * (1 + d) if math.isfinite(d) else 0.0
        if exact and math.isfinite(d):
            ub = sampled_upper_bound(spec, case.objects, state, seed=seed)
            assert d <= ub + tol, f"{tag}\nabove a sampled satisfying point at {ub}"
        try:
            if math.isfinite(d):
                answer = within(spec, case.objects, state, d + tol + 1e-12)
                assert answer != "unsat", f"{tag}\nno satisfying state within d + tol: below the infimum"
                if exact and d > tol:
                    closer = within(spec, case.objects, state, max(d - tol, 0.0))
                    assert closer != "sat", f"{tag}\na satisfying state closer than d - tol: not exact"
                    stats["unknown"] += closer == "unknown"
                stats["unknown"] += answer == "unknown"
            elif exact:
                answer = within(spec, case.objects, state, None)
                assert answer != "sat", f"{tag}\nsatisfiable, but reported inf exact"
            stats["checked"] += 1
        except SolverError:  # outside Z3's fragment (not expected with these specs)
            stats["unsupported"] += 1


def run(seeds: range) -> dict[str, int]:
    stats = {"violated": 0, "checked": 0, "unknown": 0, "unsupported": 0}
    for seed in seeds:
        check_case(seed, stats)
    return stats


def test_distance_agrees_with_the_reference_on_random_specs() -> None:
    stats = run(range(120))
    assert stats["violated"] >= 80 and stats["checked"] >= 80, stats


@pytest.mark.slow
def test_distance_agrees_with_the_reference_on_many_random_specs() -> None:
    stats = run(range(120, 4120))
    assert stats["checked"] >= 2000, stats
