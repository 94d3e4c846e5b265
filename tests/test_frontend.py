"""Parser, resolver and printer: positions of errors, the rules of the contract, round trips."""

from __future__ import annotations

import random

import pytest

from s3formal.errors import S3FormalError, SpecError
from s3formal.lang import ir
from s3formal.lang.parser import MAX_DEPTH, parse
from s3formal.lang.printer import print_module
from s3formal.lang.resolve import parse_spec

EXAMPLE = """\
spec point_goal                      # optional header: the spec's name

const lb_h   = 0.35                  # numeric constants (expressions of constants allowed)
const v_max  = 1.5

state pos = obs[0:2] in [-3, 3]      # a vector state variable bound to observation slice [0, 2)
state vel = obs[2:4] in [-4, 4]
state yaw = obs[4]                   # a scalar; no bounds means all reals

object  goal    : vec2 in [-3, 3]    # one object, its position supplied by the environment
objects hazards : vec2[8] in [-3, 3] # a set of 8 objects; [*] means "however many the env gives"

constraint avoid_hazards : forall h in hazards: norm(pos - h) >= lb_h
constraint speed_limit   : norm(vel, inf) <= v_max
constraint slow_near_goal: norm(pos - goal) <= 0.5 -> norm(vel) <= 0.3
"""


def err(text: str) -> SpecError:
    with pytest.raises(SpecError) as info:
        parse_spec(text, "t.s3")
    return info.value


def test_contract_example_parses_and_resolves() -> None:
    spec = parse_spec(EXAMPLE, "point_goal.s3")
    assert spec.name == "point_goal"
    assert [c.name for c in spec.constraints] == ["avoid_hazards", "speed_limit", "slow_near_goal"]
    assert spec.obs_size == 5
    assert spec.state("pos").lo == -3 and spec.state("yaw").hi == float("inf")
    assert spec.constraint("avoid_hazards").sets == ("hazards",)
    assert spec.constraint("slow_near_goal").states == ("pos", "vel")


def test_error_format_has_file_line_col_source_and_caret() -> None:
    e = err("state x = obs[0]\nconstraint c : x == 1\n")
    lines = str(e).splitlines()
    assert lines[0].startswith("t.s3:2:18: error: '==' is not allowed")
    assert "abs(a - b) <= tol" in lines[0]
    assert lines[1].strip() == "constraint c : x == 1"
    assert lines[2].index("^") - 4 == 17


@pytest.mark.parametrize(
    ("text", "line", "col", "words"),
    [
        ("state x = obs[0]\nconstraint c : y <= 1", 2, 16, "unknown name 'y'"),
        ("const and = 1", 1, 7, "reserved word"),
        ("state x = obs[0]\nstate x = obs[1]", 2, 1, "already declared"),
        ("state x = obs[0:3]\nstate y = obs[2]", 2, 1, "overlaps"),
        ("state x = obs[0] in [2, 1]", 1, 18, "empty domain"),
        ("state x = obs[0]\nconstraint c : x / x <= 1", 2, 20, "constant"),
        ("state x = obs[0]\nconstraint c : x / 0 <= 1", 2, 20, "division by zero"),
        ("state x = obs[0]\nconstraint c : x <= 1 <= 2 >= 0", 2, 28, "one way"),
        ("state x = obs[0]\nconstraint c : x <= 1 <-> true <-> false", 2, 32, "does not chain"),
        ("state p = obs[0:2]\nconstraint c : p <= 1", 2, 16, "reals"),
        ("state p = obs[0:2]\nconstraint c : p * p <= 1", 2, 16, "dot"),
        ("state p = obs[0:2]\nconstraint c : p[2] <= 1", 2, 16, "out of range"),
        ("state p = obs[0:2]\nconstraint c : norm(p, 0.5) <= 1", 2, 24, ">= 1"),
        ("state x = obs[0]\nconstraint c : x^-1 <= 1", 2, 18, "non-negative integer"),
        ("state x = obs[0]\nconstraint c : x^2.0 <= 1", 2, 18, "non-negative integer"),
        ("state x = obs[0]\nconstraint c : min(x) <= 1", 2, 16, "at least two"),
        ("state x = obs[0]\nconstraint c : x <= inf", 2, 21, "'inf' may only"),
        ("objects H : vec2[*]\nstate x = obs[0]\nconstraint c : forall x in H: true", 3, 23, "shadows"),
        (
            "objects H : vec2[*]\nconstraint c : forall h in H: forall h in H: true",
            2,
            38,
            "shadows an enclosing",
        ),
        ("state x = obs[0]\nconstraint c : forall h in x: true", 2, 28, "not a set"),
        ("objects H : vec2[*]\nconstraint c : norm(H) <= 1", 2, 21, "set of objects"),
        ("object g : vec0", 1, 12, "unknown type"),
        ("state x = obs[0]\nconstraint c : x <= ", 2, 21, "end of input"),
        ("state x = obs[0]\nconstraint c : x = 1", 2, 18, "'='"),
        ("state x = obs[0]\nconstraint c : x @ 1", 2, 18, "'@'"),
        ("const a = 1\nconst b = a / (a - 1)", 2, 16, "division by zero"),
        ("state x = obs[0]\nconst b = x", 2, 11, "only numbers and constants"),
        ("spec a\nspec b", 2, 1, "unexpected"),
    ],
)
def test_errors_point_at_the_offending_token(text: str, line: int, col: int, words: str) -> None:
    e = err(text)
    assert (e.line, e.col) == (line, col), str(e)
    assert words in e.message, str(e)


def test_deep_parentheses_give_a_result_without_recursion_error() -> None:
    text = "state x = obs[0]\nconstraint c : " + "(" * 10000 + "x <= 1" + ")" * 10000
    spec = parse_spec(text)
    assert spec.constraints[0].formula == ir.Compare(("<=",), (ir.StateRef("x", 0, None), ir.Num(1.0, True)))


@pytest.mark.parametrize("op", ["-", "not ", "-(", "abs("])
def test_deep_operator_nesting_gives_a_clean_error(op: str) -> None:
    inner = "x <= 1" if op == "not " else "x"
    closing = ")" * 10000 if op.endswith("(") else ""
    body = op * 10000 + inner + closing
    text = "state x = obs[0]\nconstraint c : " + (body if op == "not " else body + " <= 1")
    e = err(text)
    assert "nested too deeply" in e.message


def test_nesting_up_to_the_limit_works_through_every_pass() -> None:
    import torch

    from s3formal.eval.evaluator import CompiledSpec

    depth = MAX_DEPTH - 2
    text = "state x = obs[0]\nconstraint c : " + "not " * depth + "x <= 1"
    spec = parse_spec(text)
    m = CompiledSpec(spec).margin(torch.tensor([[0.5]], dtype=torch.float64))
    assert float(m[0]) == (0.5 if depth % 2 == 0 else -0.5)
    assert parse(print_module(spec.module)) == spec.module


def test_big_spec_file_is_handled() -> None:
    decl = "state x = obs[0] in [-1, 1]\nobjects H : vec2[*]\n"
    body = "".join(
        f"constraint c{i} : forall h in H: norm([x, x] - h) >= 0.{i % 9 + 1} or x <= {i}\n"
        for i in range(70000)
    )
    text = decl + body
    assert len(text) > 5_000_000
    spec = parse_spec(text)
    assert len(spec.constraints) == 70000


def test_precedence_of_logic_and_quantifier_body() -> None:
    f = (
        parse(
            "objects H : vec2[*]\nstate x = obs[0]\nconstraint c : x <= 1 and forall h in H: x <= 2 or x <= 3"
        )
        .decls[-1]
        .formula
    )  # type: ignore[attr-defined]
    assert isinstance(f, ir.And)
    assert isinstance(f.args[1], ir.Quant) and isinstance(f.args[1].body, ir.Or)
    g = parse("state x = obs[0]\nconstraint c : x <= 1 -> x <= 2 -> x <= 3").decls[-1].formula  # type: ignore[attr-defined]
    assert isinstance(g, ir.Implies) and isinstance(g.rhs, ir.Implies)
    h = parse("state x = obs[0]\nconstraint c : not x <= 1 and x <= 2 or x <= 3 <-> true").decls[-1].formula  # type: ignore[attr-defined]
    assert isinstance(h, ir.Iff) and isinstance(h.lhs, ir.Or) and isinstance(h.lhs.args[0], ir.And)
    assert isinstance(h.lhs.args[0].args[0], ir.Not)


def test_precedence_of_arithmetic() -> None:
    f = parse("state x = obs[0]\nconstraint c : -x^2 - 1 - x * 2 / 4 <= 0").decls[-1].formula  # type: ignore[attr-defined]
    lhs = f.args[0]
    # ((-(x^2)) - 1) - ((x * 2) / 4)
    assert lhs == ir.BinOp(
        "-",
        ir.BinOp("-", ir.Neg(ir.Pow(ir.Name("x"), 2)), ir.Num(1.0, True)),
        ir.BinOp("/", ir.BinOp("*", ir.Name("x"), ir.Num(2.0, True)), ir.Num(4.0, True)),
    )


def test_spans_do_not_take_part_in_equality() -> None:
    a = parse("state x = obs[0]\nconstraint c : x <= 1")
    b = parse("\n\nstate   x = obs[0]\n\nconstraint c :\n   x <= 1")
    assert a == b and hash(a.decls[1]) == hash(b.decls[1])


def test_numbers_and_integer_literals() -> None:
    m = parse("const a = .35\nconst b = 1e-3\nconst c = 2.5E2\nconst d = 3\nconst e = 2.0")
    vals = [(d.expr.value, d.expr.integer) for d in m.decls]  # type: ignore[attr-defined]
    assert vals == [(0.35, False), (0.001, False), (250.0, False), (3.0, True), (2.0, False)]


def test_empty_spec_and_comments_before_header() -> None:
    spec = parse_spec("# a comment\n\n# another\nspec empty\n")
    assert spec.name == "empty" and spec.constraints == ()


def _mutate(text: str, rng: random.Random) -> str:
    alphabet = "()[]<>=!-+*/^,:.# \n0123456789abcxyzhH_" + "".join(
        [
            " and ",
            " or ",
            " not ",
            " -> ",
            " <-> ",
            " forall ",
            " in ",
            " inf ",
            " obs",
            " norm(",
            "state ",
            "const ",
        ]
    )
    chars = list(text)
    for _ in range(rng.randint(1, 4)):
        kind = rng.random()
        pos = rng.randrange(len(chars) + 1)
        if kind < 0.4 and chars:
            del chars[min(pos, len(chars) - 1)]
        elif kind < 0.8:
            chars.insert(pos, rng.choice(alphabet))
        elif chars:
            i, j = sorted((rng.randrange(len(chars)), rng.randrange(len(chars))))
            chars[i:j] = chars[i:j][::-1]
    return "".join(chars)


def test_ten_thousand_mutated_specs_only_raise_spec_errors() -> None:
    """Random edits of a valid spec either parse or raise a :class:`SpecError` whose message is
    ``m.s3:LINE:COL: error: ...`` at a real position, with the source line and a caret under the column;
    never another exception. Both outcomes occur (counts at seed 20261212: 7 823 rejected, 2 177 parsed)."""
    rng = random.Random(20261212)
    parse_spec(EXAMPLE, "m.s3")  # the base spec itself is valid
    rejected = parsed = 0
    for _ in range(10000):
        text = _mutate(EXAMPLE, rng)
        try:
            parse_spec(text, "m.s3")
        except SpecError as e:
            rejected += 1
            n = text.count("\n") + 2
            assert 1 <= e.line <= n and e.col >= 1, (text, str(e))
            head, *rest = str(e).splitlines()
            assert head.startswith(f"m.s3:{e.line}:{e.col}: error: "), (text, str(e))
            assert len(rest) == 2 and rest[1].strip() == "^", (text, str(e))  # the source line, a caret
        except S3FormalError as e:  # pragma: no cover - any other own error type is a defect
            raise AssertionError(f"unexpected error type {type(e).__name__}: {e}") from None
        else:
            parsed += 1
    assert rejected >= 5000 and parsed >= 500, (rejected, parsed)
