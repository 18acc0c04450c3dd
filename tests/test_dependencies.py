"""Every third-party module the package imports is declared, and every declared dependency is
imported by something: the package, its tests or its benchmarks."""

import ast
import re
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# Distribution names where they differ from the module imported.
MODULE = {"pytest-xdist": "xdist", "nbmake": "nbmake", "ruff": "ruff", "pillow": "PIL"}
# pytest plugins (addopts), a tool, and the documentation build (a subprocess)
USED_WITHOUT_IMPORT = {
    "pytest-xdist",
    "nbmake",
    "ruff",
    "mkdocs",
    "mkdocs-material",
    "mkdocstrings-python",
    "mkdocs-jupyter",
}
# JAX's own dependencies, declared only to keep a release out (pyproject.toml says why)
CONSTRAINED = {"ml_dtypes"}
# Imported only where present, as JAX itself does: `runs/_jax_cache.py` checks a cache entry
# with zstandard when JAX compressed it so (without it, JAX uses zlib).
IF_PRESENT = {"zstandard"}


def imported(folder: str) -> set[str]:
    names = set()
    for path in (ROOT / folder).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names.add(node.module.split(".")[0])
            elif _lazily_imported(node):  # needlejax._lazy.lazy("diffrax"): imported where used
                names.add(node.args[0].value.split(".")[0])
    # ours: the package, and the tests' and benchmarks' own modules (imported by their names)
    local = {"needlejax"} | {path.stem for where in ("tests", "benchmarks") for path in (ROOT / where).glob("*.py")}
    return names - set(sys.stdlib_module_names) - local


def _lazily_imported(node: ast.AST) -> bool:
    return (
        isinstance(node, ast.Call) and getattr(node.func, "id", None) == "lazy" and len(node.args) == 1
        and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
    )  # fmt: skip


def declared(requirements: list[str]) -> set[str]:
    names = set()
    for requirement in requirements:
        name = re.split(r"[<>=!~\[;\s]", requirement, maxsplit=1)[0]
        names.add(MODULE.get(name, name))
    return names


def test_dependencies_are_the_imports():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = declared(project["dependencies"])
    extras = {name: declared(reqs) for name, reqs in project["optional-dependencies"].items()}
    package = imported("needlejax") - IF_PRESENT
    # the `images` extra is imported only where used (`_registered/itk.py`), as its own tests check
    assert package <= core | extras["images"], f"imported by needlejax but not declared: {package - core}"
    assert extras["images"] <= package, f"declared for images but not imported: {extras['images'] - package}"
    assert core - CONSTRAINED <= package, f"declared but not imported by needlejax: {core - CONSTRAINED - package}"
    tests = imported("tests")
    assert tests <= core | extras["test"], tests - core - extras["test"]
    assert extras["test"] - {MODULE.get(n, n) for n in USED_WITHOUT_IMPORT} <= tests
    bench = imported("benchmarks")
    assert bench <= core | extras["bench"], bench - core - extras["bench"]
    assert extras["bench"] <= bench
