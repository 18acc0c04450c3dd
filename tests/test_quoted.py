"""The results the docs quote cannot drift: `docs/quoted.json` holds each as its page prints
it, with the command that makes it. The page must still print every string, and (slow) the
command must still make it, rounded as quoted. Run as a script, this prints what the commands
make today, to update the file and the page together."""

import json

import pytest
from command import ROOT, run

QUOTED = json.loads((ROOT / "docs" / "quoted.json").read_text())
CASES = [name for name in QUOTED if not name.startswith("_")]


def _at(result, path: str):
    for part in path.split("."):
        result = result[int(part)] if isinstance(result, list) else result[part]
    return result


def _as_quoted(value, quoted: str) -> str:
    """`value` written as `quoted` is: as many decimals, or a whole number."""
    decimals = len(quoted.partition(".")[2])
    return f"{value:.{decimals}f}" if "." in quoted else str(round(value))


def _made(name: str) -> dict:
    result = run(*QUOTED[name]["command"], "--json", cwd=ROOT)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


@pytest.mark.parametrize("name", CASES)
def test_the_page_prints_what_the_file_holds(name):
    text = (ROOT / QUOTED[name]["page"]).read_text()
    missing = [quoted for quoted in QUOTED[name]["quotes"].values() if quoted not in text]
    assert missing == []


@pytest.mark.slow
@pytest.mark.parametrize("name", CASES)
def test_the_command_still_makes_what_the_docs_quote(name):
    made = _made(name)
    for path, quoted in QUOTED[name]["quotes"].items():
        assert _as_quoted(_at(made, path), quoted) == quoted, path


def test_the_rounding_is_the_page_s():
    assert _as_quoted(0.77695, "0.7770") == "0.7770" and _as_quoted(139, "139") == "139"
    assert _as_quoted(38.07, "38") == "38" and _as_quoted(38.7, "38") == "39"
    assert _as_quoted(8.374932, "8.37") == "8.37" and _as_quoted(8.376, "8.37") == "8.38"


if __name__ == "__main__":
    for name in CASES:
        made = _made(name)
        print(name, {path: _as_quoted(_at(made, path), quoted) for path, quoted in QUOTED[name]["quotes"].items()})
