"""The README's Python examples run as written, in order, in one namespace: docs that match
the code."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"


@pytest.mark.slow
def test_readme_python_examples_run(monkeypatch):
    monkeypatch.chdir(README.parent)  # the examples name files relative to the repository
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert len(blocks) >= 5
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)  # noqa: S102 - the README's own code
    plan = namespace["plan"]
    assert bool(plan.found) and plan.segments() == [(1, 12.0), (-1, 20.0), (1, 1.0)]  # what the README says


DOCS = sorted((README.parent / "docs").glob("*.md"))

# Results a page's examples quote in their comments: (an expression in the page's namespace,
# what it must print, as the comment prints it).
QUOTED_IN_EXAMPLES = {
    "uncertainty": [
        ("f'{estimate.p_success:.3f}, ({estimate.ci[0]:.3f}, {estimate.ci[1]:.3f})'", "0.822, (0.805, 0.838)"),
        (
            "f\"{estimate.failures['obstacle']} obstacle, {estimate.failures['missed']} missed\"",
            "319 obstacle, 37 missed",
        ),
    ],
}


@pytest.mark.slow
@pytest.mark.parametrize("page", DOCS, ids=[page.stem for page in DOCS])
def test_the_docs_python_examples_run(page, monkeypatch):
    """Every Python block of a docs page runs as written, the page's blocks in order in one
    namespace, from the repository's root: no fragment that does not run."""
    monkeypatch.chdir(README.parent)
    text = page.read_text()
    # No Python example escapes: every fence names a language this test knows, and every
    # Python one is a block it runs (a "```py" fence would otherwise be skipped silently).
    languages = re.findall(r"^```(\w+)", text, re.M)
    assert set(languages) <= {"python", "bash", "toml", "json", "text"}, page.name
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == languages.count("python")
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, str(page), "exec"), namespace)  # noqa: S102 - the docs' own code
    for expression, printed in QUOTED_IN_EXAMPLES.get(page.stem, []):
        assert printed in text and eval(expression, namespace) == printed  # noqa: S307 - the test's own expressions
