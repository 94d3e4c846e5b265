"""``s3formal check``: findings located in JSON; a spec that cannot be read, in the format asked for."""

from __future__ import annotations

import json
from pathlib import Path

from tests.cli.conftest import Cli

SPEC = "spec bad\nstate x = obs[0] in [-10, 10]\nconstraint a: x <= 0\n\nconstraint b: x >= 1\n"


def test_json_findings_carry_file_line_and_col(cli: Cli, tmp_path: Path) -> None:
    path = tmp_path / "bad.s3"
    path.write_text(SPEC, encoding="utf-8")
    r = cli("check", str(path), "--format", "json")
    assert r.returncode == 1, r.stderr
    (finding,) = json.loads(r.stdout)["findings"]
    assert finding["kind"] == "contradiction"
    assert (finding["file"], finding["line"], finding["col"]) == (str(path), 3, 1)
    assert finding["locations"] == [
        {"constraint": "a", "file": str(path), "line": 3, "col": 1},
        {"constraint": "b", "file": str(path), "line": 5, "col": 1},
    ]
    text = cli("check", str(path)).stdout  # the text form locates them the same way
    assert f"{path}:3:1: a" in text and f"{path}:5:1: b" in text


def test_a_parse_error_comes_out_in_the_format_asked_for(cli: Cli, tmp_path: Path) -> None:
    path = tmp_path / "broken.s3"
    path.write_text("spec s\nstate x = obs[0]\nconstraint c : x >= \n", encoding="utf-8")
    r = cli("check", str(path), "--format", "json")
    assert r.returncode == 2 and r.stderr == ""
    out = json.loads(r.stdout)
    assert out["status"] == "error" and out["findings"] == []
    assert out["error"] == {
        "file": str(path),
        "line": 3,
        "col": 21,
        "message": "unexpected end of input; expected an expression",
    }
    s = cli("check", str(path), "--format", "sarif")
    assert s.returncode == 2 and s.stderr == ""
    (result,) = json.loads(s.stdout)["runs"][0]["results"]
    assert result["ruleId"] == "spec-error" and result["level"] == "error"
    region = result["locations"][0]["physicalLocation"]["region"]
    assert (region["startLine"], region["startColumn"]) == (3, 21)
    t = cli("check", str(path))  # text: the usual message and caret on stderr
    assert t.returncode == 2 and t.stdout == "" and t.stderr.startswith(f"{path}:3:21: error: ")
