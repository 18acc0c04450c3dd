"""The results the docs quote cannot drift: `docs/quoted.json` holds each as its page prints
it, with the command that makes it. The page must still print every string (inside the
case's phrase, where it has one), and (slow) the command must still make it, rounded as quoted. Run as a script, this prints what the commands
make today, to update the file and the page together."""

import json
import re

import pytest
from command import ROOT, run

QUOTED = json.loads((ROOT / "docs" / "quoted.json").read_text())
CASES = [name for name in QUOTED if not name.startswith("_")]


def _at(result, path: str):
    """The value at a dotted `path`; a dict's key may hold dots itself (`"0.1"`)."""
    parts = path.split(".")
    while parts:
        if isinstance(result, list):
            result = result[int(parts.pop(0))]
            continue
        take = next(n for n in range(len(parts), 0, -1) if ".".join(parts[:n]) in result)
        result, parts = result[".".join(parts[:take])], parts[take:]
    return result


def _as_quoted(value, quoted: str) -> str:
    """`value` written as `quoted` is: as many decimals, or a whole number (words as they are)."""
    if isinstance(value, str):
        return value
    decimals = len(quoted.partition(".")[2])
    return f"{value:.{decimals}f}" if "." in quoted else str(round(value))


def _made(name: str) -> dict:
    result = run(*QUOTED[name]["command"], "--json", cwd=ROOT)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


@pytest.mark.parametrize("name", CASES)
def _words(text: str) -> str:
    return re.sub(r"\s+", " ", text)


def _phrase(case: dict) -> str:
    """The case's phrase with each `<key>` replaced by its quoted value."""
    return re.sub(r"<([^<>]+)>", lambda match: case["quotes"][match[1]], case["phrase"])


@pytest.mark.parametrize("name", CASES)
def test_the_page_prints_what_the_file_holds(name):
    case, text = QUOTED[name], _words((ROOT / QUOTED[name]["page"]).read_text())
    if "phrase" in case:
        assert _words(_phrase(case)) in text
    else:
        assert [quoted for quoted in case["quotes"].values() if quoted not in text] == []


@pytest.mark.slow
@pytest.mark.parametrize("name", CASES)
def test_the_command_still_makes_what_the_docs_quote(name):
    made = _made(name)
    for path, quoted in QUOTED[name]["quotes"].items():
        assert _as_quoted(_at(made, path), quoted) == quoted, path


def test_a_phrase_holds_its_values_and_a_key_may_hold_dots():
    case = {"phrase": "p̂ ≈ <p>, at <q.0.5> s", "quotes": {"p": "0.95", "q.0.5": "32.0"}}
    assert _phrase(case) == "p̂ ≈ 0.95, at 32.0 s"
    assert _at({"q": {"0.5": 32.0}, "c": [[1, 8.0]]}, "q.0.5") == 32.0
    assert _at({"q": {"0.5": 32.0}, "c": [[1, 8.0]]}, "c.0.1") == 8.0


def test_the_rounding_is_the_page_s():
    assert _as_quoted(0.77695, "0.7770") == "0.7770" and _as_quoted(139, "139") == "139"
    assert _as_quoted(38.07, "38") == "38" and _as_quoted(38.7, "38") == "39"
    assert _as_quoted(8.374932, "8.37") == "8.37" and _as_quoted(8.376, "8.37") == "8.38"


if __name__ == "__main__":
    for name in CASES:
        made = _made(name)
        print(name, {path: _as_quoted(_at(made, path), quoted) for path, quoted in QUOTED[name]["quotes"].items()})
