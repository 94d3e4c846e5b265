"""Normal forms (NNF, CNF, DNF, Tseitin), ``s3formal normalize`` and ``s3formal prove``.

Each normal form is proved equivalent to its input by Z3 over the domain (the Tseitin CNF: a conservative
extension, ``F(x) <-> exists t. T(x, t)``), on every shipped spec and on random formulas.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import z3
from hypothesis import given, settings

from s3formal.check.prove import Prover, encode_normal_form, margin, prove_spec
from s3formal.lang import ir
from s3formal.lang.nnf import nnf
from s3formal.lang.normal import (
    DefLit,
    NormalFormTooLarge,
    cnf,
    dnf,
    flip,
    fold_constants,
    simplify_cnf,
    simplify_dnf,
    tseitin,
)
from s3formal.lang.resolve import load_spec, parse_spec
from tests.strategies import formula, spec_text

ROOT = Path(__file__).resolve().parents[2]
ALL_SPECS = sorted((ROOT / "specs").glob("*.s3")) + sorted((ROOT / "specs" / "examples").glob("*.s3"))
# specs/examples/unknown.s3 (the gallery's `unknown`) has a norm of order 1.5, which Z3 is not given
UNENCODABLE = {"unknown.s3"}
SHIPPED = [p for p in ALL_SPECS if p.name not in UNENCODABLE]
X = "state x = obs[0] in [-3, 3]\nstate y = obs[1] in [-3, 3]\nstate z = obs[2] in [-3, 3]\n"


def atoms(text: str) -> tuple[ir.Formula, ...]:
    spec = parse_spec(X + f"constraint c: {text}\n")
    f = spec.constraints[0].formula
    return f.args if isinstance(f, ir.And | ir.Or) else (f,)


def all_forms_proved(prover: Prover, c: object) -> list[str]:
    """The statuses of NNF, CNF (or Tseitin), DNF and Tseitin for one constraint (``proved`` expected)."""
    f = prover.enc.formula(c.formula)  # type: ignore[attr-defined]
    g = prover.expanded(c)  # type: ignore[arg-type]
    n = fold_constants(nnf(g))
    out = [prover.equivalent("c", "nnf", f, encode_normal_form(prover.enc, "nnf", n)).status]
    for form, make in (("cnf", cnf), ("dnf", lambda h, n: dnf(h, n, simplify=True))):
        try:
            value = make(g, 64)
        except NormalFormTooLarge:
            continue
        out.append(prover.equivalent("c", form, f, encode_normal_form(prover.enc, form, value)).status)
    out += [o.status for o in prover.conservative("c", "tseitin", f, tseitin(g))]
    return out


# -- the forms themselves ------------------------------------------------------------------------------------
def test_cnf_and_dnf_conventions() -> None:
    t, f = ir.BoolConst(True), ir.BoolConst(False)
    assert cnf(t) == [] and cnf(f) == [()]
    assert dnf(t) == [()] and dnf(f) == []
    a, b = atoms("x <= 0 and y <= 0")
    assert cnf(ir.Or((a, ir.And((b, f))))) == [(a,)]  # false units disappear
    assert cnf(ir.And((a, t, ir.Or((b, t))))) == [(a,)]  # true units and true clauses disappear


def test_chains_split_into_single_comparisons() -> None:
    (c,) = atoms("0 <= x <= 1")
    assert [len(cl) for cl in cnf(c)] == [1, 1]
    assert all(len(a.ops) == 1 for cl in cnf(c) for a in cl)


def test_simplification_drops_tautologies_duplicates_and_absorbed_clauses() -> None:
    a, b, c = atoms("x <= 0 and y <= 0 and z <= 0")
    assert flip(a) == atoms("x > 0")[0]
    assert simplify_cnf([(a, flip(a), b), (c,)]) == [(c,)]  # a clause with a and not a is true
    assert simplify_dnf([(a, flip(a)), (c,)]) == [(c,)]  # a disjunct with a and not a is false
    assert simplify_cnf([(a, b), (a,), (b, a, b)]) == [(a,)]  # duplicates and the absorbed clause go
    assert simplify_cnf([(a, b), (b, a)]) == [(a, b)]
    # (a or b) and (a or not b) keeps both: they are not absorbed, only resolvable
    assert len(simplify_cnf([(a, b), (a, flip(b))])) == 2


def test_cnf_distributes_and_limits() -> None:
    spec = parse_spec(X + "constraint c: (x <= 0 and y <= 0) or (x >= 1 and z >= 1)\n")
    g = spec.constraints[0].formula
    assert len(cnf(g)) == 4 and len(dnf(g)) == 2
    big = " and ".join(f"(x <= {i} or y <= {i})" for i in range(10))
    spec = parse_spec(X + f"constraint c: not ({big})\n")
    with pytest.raises(NormalFormTooLarge):
        cnf(spec.constraints[0].formula, limit=100)
    t = tseitin(spec.constraints[0].formula)
    assert t.definitions >= 10 and len(t.clauses) < 60
    assert any(isinstance(x, DefLit) for cl in t.clauses for x in cl)


def test_fold_constants() -> None:
    a, b = atoms("x <= 0 and y <= 0")
    t, f = ir.BoolConst(True), ir.BoolConst(False)
    assert fold_constants(ir.And((a, t, ir.And((b, a))))) == ir.And((a, b))
    assert fold_constants(ir.Or((a, ir.And((b, f))))) == a
    assert fold_constants(ir.Or((a, t))) == t and fold_constants(ir.And((t, t))) == t


def test_tseitin_of_constants_and_atoms() -> None:
    assert tseitin(ir.BoolConst(True)).clauses == ()
    assert tseitin(ir.BoolConst(False)).clauses == ((),)
    (a,) = atoms("x <= 0")
    assert tseitin(a).clauses == ((a,),) and tseitin(a).definitions == 0


# -- equivalence proved by Z3 -------------------------------------------------------------------------------
@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: str(p.relative_to(ROOT)))
def test_normal_forms_of_shipped_specs_are_proved_equivalent(path: Path) -> None:
    spec = load_spec(path)
    prover = Prover(spec, timeout_s=20)
    for c in spec.constraints:
        assert set(all_forms_proved(prover, c)) == {"proved"}, c.name


@settings(max_examples=30, deadline=None)
@given(formula(depth=2))
def test_normal_forms_of_random_formulas_are_proved_equivalent(f: ir.Formula) -> None:
    spec = parse_spec(spec_text(f))
    prover = Prover(spec, timeout_s=5)
    statuses = all_forms_proved(prover, spec.constraints[0])
    assert "failed" not in statuses  # an "unknown" is a timeout of the nonlinear solver, never a wrong form


def test_a_wrong_normal_form_fails_with_a_counterexample() -> None:
    spec = parse_spec(X + "constraint c: x <= 0 or y <= 0\n")
    prover = Prover(spec)
    f = prover.enc.formula(spec.constraints[0].formula)
    wrong = encode_normal_form(prover.enc, "dnf", [(atoms("x <= 0")[0],)])
    out = prover.equivalent("c", "dnf", f, wrong)
    assert out.status == "failed" and set(out.counterexample) == {"x", "y", "z"}


# -- the margin --------------------------------------------------------------------------------------------
def test_margin_follows_the_table() -> None:
    spec = parse_spec(X + "constraint c: (x <= 1 -> y >= 2) and not (z < 0) and true\n")
    prover = Prover(spec)
    rho = margin(prover.enc, prover.expanded(spec.constraints[0]))
    s = z3.Solver()
    xs = prover.domain.state_vars()
    s.add(xs[0] == 0, xs[1] == 1, xs[2] == 3)
    s.check()
    # min(max(-(1 - 0), 1 - 2), -(0 - 3)) = min(-1, 3) = -1
    assert s.model().eval(rho).as_long() == -1
    assert margin(prover.enc, ir.BoolConst(True)) == float("inf")
    assert margin(prover.enc, ir.Or((ir.BoolConst(False), ir.BoolConst(False)))) == float("-inf")


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: str(p.relative_to(ROOT)))
def test_prove_shipped_specs(path: Path) -> None:
    outcomes = prove_spec(load_spec(path), timeout_s=20)
    assert outcomes and all(o.status == "proved" for o in outcomes), [o.line() for o in outcomes]


@settings(max_examples=30, deadline=None)
@given(formula(depth=2))
def test_margin_of_random_formulas_is_proved_sound(f: ir.Formula) -> None:
    spec = parse_spec(spec_text(f))
    prover = Prover(spec, timeout_s=5)
    outcomes = prover.soundness(spec.constraints[0])
    assert not [o.line() for o in outcomes if o.status == "failed"]


def test_prove_lists_the_norm_atoms_obligation() -> None:
    outcomes = prove_spec(load_spec(ROOT / "specs" / "examples" / "point_goal.s3"))
    lines = [o.line() for o in outcomes]
    want = "avoid_hazards: norm atoms: the root-free encoding of 2 comparisons equals t op e: proved"
    assert want in lines


def test_prove_reports_an_unencodable_constraint_as_unknown() -> None:
    outcomes = prove_spec(load_spec(ROOT / "specs" / "examples" / "unknown.s3"))
    assert [(o.constraint, o.status) for o in outcomes if o.status != "proved"] == [
        ("near_origin", "unknown")
    ]
    assert "order 1.5" in outcomes[0].line() or any("order 1.5" in o.detail for o in outcomes)


def test_prove_catches_an_unsound_margin(monkeypatch: pytest.MonkeyPatch) -> None:
    from s3formal.check import prove

    spec = parse_spec(X + "constraint c: x <= 1\n")
    real = prove.margin
    monkeypatch.setattr(prove, "margin", lambda enc, f: real(enc, f) + 1)  # off by one: unsound
    outcomes = prove_spec(spec)
    bad = [o for o in outcomes if o.status == "failed"]
    assert [o.obligation for o in bad] == ["margin sign: rho > 0 -> holds"] and bad[0].counterexample


# -- the command line ---------------------------------------------------------------------------------------
def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "s3formal", *args], capture_output=True, text=True, cwd=ROOT, timeout=120
    )


def test_cli_normalize_and_prove(tmp_path: Path) -> None:
    p = cli("normalize", "specs/examples/point_goal.s3", "--form", "cnf", "--count", "hazards=3", "--verify")
    assert p.returncode == 0, p.stderr
    assert "hazards[2]" in p.stdout and p.stdout.count("verified") == 3 and "hazards: 3" in p.stdout

    big = " and ".join(f"(x <= {i} or y <= {i})" for i in range(10))
    spec = tmp_path / "big.s3"
    spec.write_text(X + f"constraint wide: {big}\n")
    p = cli("normalize", str(spec), "--form", "dnf", "--limit", "50")
    assert p.returncode == 2 and "wide" in p.stderr and "--form cnf" in p.stderr and "--limit" in p.stderr
    spec.write_text(X + f"constraint wide: not ({big})\n")
    p = cli("normalize", str(spec), "--form", "cnf", "--limit", "50", "--verify")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "tseitin" in p.stdout and "_t1" in p.stdout and "equisatisfiable" in p.stdout
    assert "verified" in p.stdout

    p = cli("prove", "specs/cartpole.s3")
    assert p.returncode == 0 and "obligations proved" in p.stdout and "failed" not in p.stdout
    p = cli("prove", "specs/examples/point_goal.s3", "--count", "nope=2")
    assert p.returncode == 2 and "--count" in p.stderr


def test_normalize_does_not_import_torch_or_cvxpy() -> None:
    code = (
        "import sys\n"
        "from s3formal.cli.main import main\n"
        "main(['normalize', 'specs/cartpole.s3', '--form', 'dnf', '--verify'])\n"
        "main(['prove', 'specs/cartpole.s3'])\n"
        "assert 'torch' not in sys.modules and 'cvxpy' not in sys.modules, 'torch or cvxpy imported'\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert p.returncode == 0, p.stderr
