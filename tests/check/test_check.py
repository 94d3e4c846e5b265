"""``s3formal check``: each finding kind on small specs, minimal cores, the CLI, and the shipped specs."""

from __future__ import annotations

import json
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import pytest
import z3

from s3formal.check import witness
from s3formal.check.encode import Encoder, Unsupported, build_domain
from s3formal.check.findings import Report, check_spec
from s3formal.errors import ConfigError
from s3formal.lang import ir
from s3formal.lang.resolve import parse_spec

ROOT = Path(__file__).resolve().parents[2]
# The gallery specs (an .expected.json beside them, tests/check/test_gallery.py) have findings on purpose.
GALLERY = {
    p.name.removesuffix(".expected.json") for p in (ROOT / "specs" / "examples").glob("*.expected.json")
}
SHIPPED = sorted((ROOT / "specs").glob("*.s3")) + sorted(
    p for p in (ROOT / "specs" / "examples").glob("*.s3") if p.stem not in GALLERY
)


def check(text: str, timeout_s: float = 10.0, **kw: object) -> Report:
    """Check spec text; a generous time limit keeps the verdicts stable on a loaded machine."""
    return check_spec(parse_spec(text, "t.s3"), timeout_s=timeout_s, **kw)  # type: ignore[arg-type]


def kinds(report: Report) -> list[tuple[str, list[str]]]:
    return [(f.kind, f.constraints) for f in report.findings]


X = "state x = obs[0] in [-3, 3]\nstate y = obs[1] in [-3, 3]\nstate z = obs[2] in [-3, 3]\n"
P = "state p = obs[0:2] in [-5, 5]\n"


# -- contradiction -------------------------------------------------------------------------------------------
def test_contradiction_pair() -> None:
    r = check(X + "constraint a: x <= 0\nconstraint b: x >= 1\n")
    assert kinds(r) == [("contradiction", ["a", "b"])]
    assert r.exit_code() == 1 and r.status == "findings"


def test_contradiction_single_constraint_is_a_one_element_core() -> None:
    r = check(X + "constraint a: y <= 1\nconstraint b: x >= 4\n")
    assert kinds(r) == [("contradiction", ["b"])]


def test_disjoint_contradictions_are_all_reported() -> None:
    r = check(X + "constraint a: x <= 0\nconstraint b: y <= 0\nconstraint c: x >= 1\nconstraint d: y >= 1\n")
    assert sorted(map(tuple, (f.constraints for f in r.findings))) == [("a", "c"), ("b", "d")]
    assert {f.kind for f in r.findings} == {"contradiction"}


def test_minimal_core_of_three_among_five() -> None:
    text = X + (
        "constraint c1: z <= 0\nconstraint c2: x >= 1\nconstraint c3: z >= -1\n"
        "constraint c4: y >= 1\nconstraint c5: x + y <= 1.5\n"
    )
    r = check(text)
    assert kinds(r) == [("contradiction", ["c2", "c4", "c5"])]
    # minimality, asked of Z3 directly: the core is unsat, and removing any member makes it sat
    spec = parse_spec(text)
    d = build_domain(spec)
    enc = Encoder(d)
    f = {c.name: enc.formula(c.formula) for c in spec.constraints}
    core = r.findings[0].constraints

    def sat(names: list[str]) -> z3.CheckSatResult:
        s = z3.Solver()
        s.add(*d.state_bounds(), *enc.aux_defs, *[f[n] for n in names])
        return s.check()

    assert sat(core) == z3.unsat
    for n in core:
        assert sat([m for m in core if m != n]) == z3.sat


def test_quantifier_contradiction_over_a_fixed_set() -> None:
    text = P + "objects hs : vec2[3] in [0, 0]\nconstraint far: forall h in hs: norm(p - h) >= 1\n"
    text += "constraint near: norm(p) <= 0.5\n"
    assert kinds(check(text)) == [("contradiction", ["far", "near"])]


# -- vacuous -------------------------------------------------------------------------------------------------
def test_vacuous() -> None:
    r = check(X + "constraint a: x <= 5\n")
    assert kinds(r) == [("vacuous", ["a"])]
    assert r.exit_code() == 1


def test_vacuous_is_reported_even_when_contradictory_and_never_as_redundant() -> None:
    r = check(X + "constraint a: x <= 0\nconstraint b: x >= 1\nconstraint c: y <= 3\n")
    assert kinds(r) == [("contradiction", ["a", "b"]), ("vacuous", ["c"])]
    r = check(X + "constraint a: x <= 0\nconstraint c: x <= 3\n")
    assert kinds(r) == [("vacuous", ["c"])]


# -- redundant -----------------------------------------------------------------------------------------------
def test_redundant() -> None:
    r = check(X + "constraint a: x <= 0\nconstraint b: x <= 1\n")
    assert kinds(r) == [("redundant", ["b"])]
    assert r.findings[0].implied_by == ["a"]


def test_redundant_implied_by_is_minimal() -> None:
    text = "constraint a: x <= 0\nconstraint w: z >= 0\nconstraint b: y <= 0\nconstraint c: x + y <= 0\n"
    r = check(X + text)
    assert kinds(r) == [("redundant", ["c"])]
    assert r.findings[0].implied_by == ["a", "b"]


def test_of_two_equivalent_constraints_only_the_later_is_redundant() -> None:
    r = check(X + "constraint a: x <= 1\nconstraint b: not (x > 1)\n")
    assert kinds(r) == [("redundant", ["b"])]


def test_no_redundancy_on_a_contradictory_spec() -> None:
    r = check(X + "constraint a: x <= 0\nconstraint b: x >= 1\nconstraint c: x <= 1\n")
    assert [f.kind for f in r.findings] == ["contradiction"]


# -- norms ---------------------------------------------------------------------------------------------------
def test_two_norm_balls_apart_contradict() -> None:
    r = check(P + "constraint a: norm(p) <= 1\nconstraint b: norm(p - [3, 0]) <= 1\n")
    assert kinds(r) == [("contradiction", ["a", "b"])]


def test_one_norm_implies_inf_norm() -> None:
    r = check(P + "constraint a: norm(p, 1) <= 1\nconstraint b: norm(p, inf) <= 1\n")
    assert kinds(r) == [("redundant", ["b"])] and r.findings[0].implied_by == ["a"]


def test_norms_nested_in_arithmetic_use_exact_auxiliaries() -> None:
    # the triangle inequality: norm(p) + norm(p - [3, 0]) >= 3 everywhere
    r = check(P + "constraint a: norm(p) + norm(p - [3, 0]) <= 2.9\n")
    assert kinds(r) == [("contradiction", ["a"])]
    r = check(P + "constraint a: 2 * norm(p, 3) <= 2\nconstraint b: norm(p, inf) <= 1\n")
    assert kinds(r) == [("redundant", ["b"])]
    r = check(P + "constraint a: norm(p, 4) <= 1\nconstraint b: norm(p) <= 1\n")
    assert kinds(r) == [("redundant", ["a"])]  # the 2-ball lies inside the 4-ball


def test_non_integer_norm_order_is_unknown_not_approximated() -> None:
    r = check(P + "constraint a: norm(p, 1.5) <= 1\nconstraint b: p[0] <= 6\n")
    unk = [f for f in r.findings if f.kind == "unknown"]
    assert [f.constraints for f in unk] == [["a"]] and "1.5" in (unk[0].reason or "")
    assert ("vacuous", ["b"]) in kinds(r)  # the rest is still checked
    spec = parse_spec(P + "constraint a: norm(p, 2.5) <= 1\n")
    with pytest.raises(Unsupported):
        Encoder(build_domain(spec)).formula(spec.constraints[0].formula)


# -- layout_dependent and unknown ----------------------------------------------------------------------------
def test_layout_dependent_with_a_witness_layout() -> None:
    r = check("state x = obs[0] in [0, 10]\nobject a : real in [0, 10]\nconstraint c: x >= a + 5\n")
    assert kinds(r) == [("layout_dependent", ["c"])]
    f = r.findings[0]
    assert f.witness is not None and 5 < f.witness["objects"]["a"] <= 10
    assert r.exit_code() == 0 and r.exit_code(strict=True) == 1


def test_not_layout_dependent() -> None:
    r = check("state x = obs[0] in [0, 10]\nobject a : real in [0, 10]\nconstraint c: x >= a - 5\n")
    assert r.findings == [] and r.status == "ok"


def test_timeout_gives_unknown_with_the_reason() -> None:
    text = "state p = obs[0:3] in [-1, 1]\nobjects h : vec3[*] in [-1, 1]\n"
    text += "constraint c: forall q in h: norm(p - q, 3) >= 0.5\n"
    r = check(text, timeout_s=0.05)
    unk = [f for f in r.findings if f.kind == "unknown"]
    assert unk and all(f.reason for f in unk)
    assert r.exit_code() == 0 and r.exit_code(strict=True) == 1


def test_a_model_that_fails_the_exact_recheck_becomes_unknown(monkeypatch: pytest.MonkeyPatch) -> None:
    from s3formal.check import findings

    monkeypatch.setattr(findings.witness, "holds", lambda f, pt, env=None: False)
    r = check(X + "constraint a: x <= 0\n")
    assert [f.kind for f in r.findings] == ["unknown"]
    assert r.findings[0].reason == "the solver's model failed the exact re-check"


def test_counts_of_star_sets() -> None:
    text = P + "objects hs : vec2[*] in [-5, 5]\nconstraint far: forall h in hs: norm(p - h) >= 1\n"
    assert check(text).counts == {"hs": 2}
    assert check(text, counts={"hs": 4}).to_json()["counts"] == {"hs": 4}
    with pytest.raises(ConfigError):
        check(text, counts={"nope": 1})
    with pytest.raises(ConfigError):
        check(P + "objects hs : vec2[3]\nconstraint c: forall h in hs: p[0] <= h[0]\n", counts={"hs": 1})


def test_empty_spec_reports_nothing() -> None:
    assert check(X).to_json() == {"spec": "t", "status": "ok", "findings": []}


# -- the exact evaluator -------------------------------------------------------------------------------------
def test_witness_evaluator_is_exact() -> None:
    text = "constraint a: norm(p) <= 5\nconstraint b: norm(p) < 5\nconstraint c: norm(p, 1) <= 7\n"
    spec = parse_spec(P + text)
    pt = witness.Point(states={"p": [Fraction(3), Fraction(4)]})
    assert [witness.holds(c.formula, pt) for c in spec.constraints] == [True, False, True]
    # an irrational norm on the boundary cannot be decided in floats: undetermined, never a wrong verdict
    spec = parse_spec(P + "constraint a: norm(p) <= 1.4142135623730951\n")
    pt = witness.Point(states={"p": [Fraction(1), Fraction(1)]})
    assert witness.holds(spec.constraints[0].formula, pt) is None
    assert witness.holds(ir.BoolConst(True), pt) is True


# -- the command line ----------------------------------------------------------------------------------------
def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "s3formal", "check", *args]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=60)


def test_cli_json_and_exit_codes(tmp_path: Path) -> None:
    bad = tmp_path / "bad.s3"
    bad.write_text(X + "constraint a: x <= 0\nconstraint b: x >= 1\nconstraint c: x <= 5\n")
    p = run_cli(str(bad), "--format", "json")
    assert p.returncode == 1, p.stderr
    out = json.loads(p.stdout)
    assert set(out) == {"spec", "status", "findings"} and out["status"] == "findings" and out["spec"] == "bad"
    for f in out["findings"]:
        assert {"kind", "constraints", "message"} <= set(f) and isinstance(f["constraints"], list)
    assert [f["kind"] for f in out["findings"]] == ["contradiction", "vacuous"]

    ok = run_cli("specs/cartpole.s3", "--format", "json")
    assert ok.returncode == 0
    assert json.loads(ok.stdout) == {"spec": "cartpole", "status": "ok", "findings": []}

    text = run_cli(str(bad))
    assert text.returncode == 1 and f"{bad}:4:1: a" in text.stdout and "constraint a: x <= 0" in text.stdout

    broken = tmp_path / "broken.s3"
    broken.write_text("state x = obs[0]\nconstraint a: x <= y\n")
    p = run_cli(str(broken))
    assert p.returncode == 2 and f"{broken}:2:" in p.stderr and "error:" in p.stderr and "^" in p.stderr


def test_cli_strict_count_and_timeout(tmp_path: Path) -> None:
    lay = tmp_path / "lay.s3"
    lay.write_text("state x = obs[0] in [0, 10]\nobject a : real in [0, 10]\nconstraint c: x >= a + 5\n")
    assert run_cli(str(lay)).returncode == 0
    assert run_cli(str(lay), "--strict").returncode == 1
    p = run_cli("specs/examples/point_goal.s3", "--format", "json", "--count", "hazards=3", "--timeout", "5")
    assert p.returncode == 0 and json.loads(p.stdout)["counts"] == {"hazards": 3}
    p = run_cli("specs/examples/point_goal.s3", "--count", "hazards")
    assert p.returncode == 2 and "--count" in p.stderr
    p = run_cli("specs/cartpole.s3", "--timeout", "0")
    assert p.returncode == 2 and "--timeout" in p.stderr


def test_check_does_not_import_torch_or_cvxpy() -> None:
    code = (
        "import sys\n"
        "from s3formal.cli.main import main\n"
        "import s3formal.check.findings, s3formal.check.report, s3formal.check.witness\n"
        "main(['check', 'specs/cartpole.s3'])\n"
        "assert 'torch' not in sys.modules and 'cvxpy' not in sys.modules, 'torch or cvxpy imported'\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert p.returncode == 0, p.stderr


# -- the shipped specs ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: str(p.relative_to(ROOT)))
def test_shipped_specs_have_no_blocking_findings(path: Path) -> None:
    from s3formal.lang.resolve import load_spec

    r = check_spec(load_spec(path))
    assert not [f for f in r.findings if f.kind in ("contradiction", "vacuous", "redundant")], r.to_json()


def test_layout_question_takes_its_inputs_and_returns_its_finding() -> None:
    from s3formal.check.layout import LayoutFinding, LayoutQuestion

    def ask(text: str, timeout_s: float = 2.0) -> LayoutFinding | None:
        spec = parse_spec(text)
        domain = build_domain(spec)
        enc = Encoder(domain)
        formulas = [enc.formula(c.formula) for c in spec.constraints]
        return LayoutQuestion(spec, domain, enc, spec.constraints, formulas, timeout_s).run()

    head = "state x = obs[0] in [0, 10]\nobject a : real in [0, 10]\n"
    found = ask(head + "constraint c: x >= a + 5\n")
    assert found is not None and found.kind == "layout_dependent" and found.reason is None
    assert found.witness is not None and 5 < found.witness["objects"]["a"] <= 10
    assert found.message.startswith("some layout in the domain leaves no state")
    assert ask(head + "constraint c: x >= a - 5\n") is None
