"""``print`` keeps comments (and is a formatter: printing twice changes nothing); ``prove``'s [*] note;
plurals and numbers a person reads."""

from __future__ import annotations

import math
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from s3formal import parse_spec
from s3formal.cli.print_cmd import print_with_comments
from s3formal.fmt import count, layout, number
from s3formal.lang.printer import print_module
from tests.cli.conftest import ROOT, Cli

SOURCE = """# header comment
spec demo   # the name

const   lim = 2   # a limit
# about x
state x = obs[0]  in [-5, 5]


# the constraint, over two lines
constraint c :  x <= lim and   # first half
    x >= -lim
# trailing comment
"""

EXPECTED = """# header comment
spec demo  # the name

const lim = 2  # a limit
# about x
state x = obs[0] in [-5, 5]

# the constraint, over two lines
constraint c : x <= lim and x >= -lim  # first half
# trailing comment
"""


def test_print_keeps_comments_and_blank_lines(cli: Cli, tmp_path: Path) -> None:
    path = tmp_path / "demo.s3"
    path.write_text(SOURCE, encoding="utf-8")
    r = cli("print", str(path))
    assert r.returncode == 0, r.stderr
    assert r.stdout == EXPECTED
    path.write_text(r.stdout, encoding="utf-8")
    assert cli("print", str(path)).stdout == EXPECTED  # a formatter: the second pass changes nothing
    bare = cli("print", str(path), "--no-comments").stdout
    assert "#" not in bare and bare == print_module(parse_spec(SOURCE).module)


SHIPPED = sorted((ROOT / "specs").glob("*.s3"))
_comment = st.text(alphabet="abc xyz#=-*", max_size=12).map(lambda s: "# " + s)


@given(
    st.sampled_from(SHIPPED),
    st.lists(st.tuples(st.booleans(), st.one_of(st.none(), _comment), st.one_of(st.none(), _comment))),
)
def test_printing_keeps_the_module_and_every_comment(path: Path, edits: list) -> None:
    """Random comment lines, trailing comments and blank lines added to a shipped spec: the printed text
    parses to the same module, holds every comment, and printing it again gives it back."""
    lines = path.read_text(encoding="utf-8").splitlines()
    out: list[str] = []
    for i, line in enumerate(lines):
        blank, before, after = edits[i] if i < len(edits) else (False, None, None)
        out += [""] if blank else []
        out += [before] if before else []
        code = line.split("#")[0].rstrip()
        out.append(line + ("  " + after if after and code and "#" not in line else ""))
    text = "\n".join(out) + "\n"
    spec = parse_spec(text, str(path))
    printed = print_with_comments(spec.module, text)
    assert print_module(parse_spec(printed).module) == print_module(spec.module)
    comments = lambda t: sorted(x[x.index("#"):].rstrip() for x in t.splitlines() if "#" in x)  # noqa: E731
    assert comments(printed) == comments(text)
    assert print_with_comments(parse_spec(printed).module, printed) == printed


def test_prove_prints_the_count_note_as_check_does(cli: Cli) -> None:
    spec = str(ROOT / "specs" / "examples" / "point_goal.s3")
    check = cli("check", spec).stdout.splitlines()[0]
    assert check.startswith("note: sets of any size ([*]) are checked with a fixed number of elements")
    prove = cli("prove", spec, "--count", "hazards=3").stdout.splitlines()
    assert prove[0] == cli("check", spec, "--count", "hazards=3").stdout.splitlines()[0]
    assert "(hazards: 3)" in prove[0]
    assert prove[-1].endswith(" obligations proved") and "(s)" not in "\n".join(prove)


def test_plurals_and_witness_numbers(cli: Cli) -> None:
    r = cli("check", str(ROOT / "specs" / "examples" / "layout_dependent.s3"))
    assert "e.g. wall = 5.83871\n" in r.stdout
    ok = cli("check", str(ROOT / "specs" / "cartpole.s3")).stdout
    assert ok.strip().endswith("ok (2 constraints, no findings)") and "(s)" not in ok
    assert count(1, "seed") == "1 seed" and count(2, "seed") == "2 seeds" and count(0, "run") == "0 runs"
    assert layout({"wall": 5.838709677419355, "h": [[1.0, 0.5]]}) == "wall = 5.83871, h = [[1, 0.5]]"


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_number_has_six_significant_digits(x: float) -> None:
    shown = number(x)
    assert len(shown.replace("-", "").replace(".", "").split("e")[0].lstrip("0")) <= 6
    assert math.isclose(float(shown), x, rel_tol=5e-6, abs_tol=0.0) or float(shown) == x
