import ast
import dataclasses
import enum
import importlib
import inspect
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import needlejax as nj

# Every public module, found rather than listed: a new module is checked the day it lands.
MODULES = sorted(
    f"needlejax.{path.stem}"
    for path in (Path(__file__).resolve().parent.parent / "needlejax").glob("*.py")
    if not path.stem.startswith("_")
)


def test_import_changes_no_global_configuration():
    code = (
        "import jax, matplotlib; x64, backend = jax.config.jax_enable_x64, matplotlib.get_backend()\n"
        "import needlejax, needlejax.plotting\n"
        "assert (jax.config.jax_enable_x64, matplotlib.get_backend()) == (x64, backend)\n"
        "print(x64)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"


def _public(module):
    for name, value in vars(module).items():
        if not name.startswith("_") and getattr(value, "__module__", None) == module.__name__:
            if inspect.isclass(value) or inspect.isfunction(value):
                yield name, value


def _section(doc: str, title: str) -> str:
    """The indented block under `title:` in a Google-style docstring."""
    match = re.search(rf"^([ \t]*){title}:\n((?:\1[ \t]+.*\n?|[ \t]*\n)*)", doc, re.M)
    return match.group(2) if match else ""


def _function_problems(name, function, skip_first=False, doc=None):
    doc = doc if doc is not None else inspect.getdoc(function) or ""
    if not doc.strip():
        return [f"{name}: no docstring"]
    parameters = [
        p.name
        for p in inspect.signature(function).parameters.values()
        if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    ][1 if skip_first else 0 :]
    problems = []
    if parameters:
        args = _section(doc, "Args")
        problems += [
            f"{name}: argument {p!r} not under Args:" for p in parameters if not re.search(rf"^\s+{p}\b.*:", args, re.M)
        ]
    returns = inspect.signature(function).return_annotation
    if parameters and returns not in (None, "None") and "Returns:" not in doc and "Yields:" not in doc:
        problems.append(f"{name}: no Returns:")
    return problems


def _attribute_docstrings(cls) -> set[str]:
    """Fields and members followed by a string in the class body (as griffe reads them)."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    documented = set()
    for statement, following in zip(body, body[1:]):
        if isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant):
            if isinstance(statement, ast.AnnAssign):
                documented.add(statement.target.id)
            elif isinstance(statement, ast.Assign):
                documented.update(t.id for t in statement.targets if isinstance(t, ast.Name))
    return documented


def _class_problems(name, cls):
    doc = cls.__doc__ or ""
    if not doc.strip() or doc.startswith(f"{cls.__name__}("):  # NamedTuple's and dataclass's generated doc
        return [f"{name}: no docstring of its own"]
    if issubclass(cls, enum.Enum):
        fields = [member.name for member in cls]
    elif hasattr(cls, "_fields"):
        fields = list(cls._fields)
    elif dataclasses.is_dataclass(cls):
        fields = [f.name for f in dataclasses.fields(cls)]
    else:
        fields = []
    documented = _attribute_docstrings(cls)
    args = _section(inspect.cleandoc(doc), "Args")
    problems = [
        f"{name}.{field}: undocumented field"
        for field in fields
        if field not in documented and not re.search(rf"^\s+{field}\b.*:", args, re.M)
    ]
    for method_name, method in vars(cls).items():
        if method_name.startswith("_") or method_name == "__call__":
            method_name = "__call__" if method_name == "__call__" else None
        if method_name and inspect.isfunction(method):  # a docstring may be inherited
            doc = inspect.getdoc(getattr(cls, method_name)) or ""
            problems += _function_problems(f"{name}.{method_name}", method, skip_first=True, doc=doc)
        elif method_name and isinstance(method, property) and not (method.__doc__ or "").strip():
            problems.append(f"{name}.{method_name}: undocumented property")
    return problems


@pytest.mark.parametrize("module_name", MODULES)
def test_every_public_name_is_documented(module_name):
    """Google style, as the docs site renders it: every argument under `Args:`, a `Returns:`,
    a docstring of the class's own (not the one NamedTuple or a dataclass writes), and every
    field, enum member, method and property documented."""
    module = importlib.import_module(module_name)
    problems = []
    for name, value in _public(module):
        problems += _class_problems(name, value) if inspect.isclass(value) else _function_problems(name, value)
    assert problems == []


def test_the_checker_catches_what_it_should():
    from typing import NamedTuple

    class Bare(NamedTuple):
        x: float

    def half(a: float, b: float) -> float:
        """Half.

        Args:
            a: a number.
        """

    assert _class_problems("Bare", Bare) == ["Bare: no docstring of its own"]
    assert _function_problems("half", half) == ["half: argument 'b' not under Args:", "half: no Returns:"]


def test_lazy_exports_are_the_static_imports():
    """`needlejax/__init__.py` names each export twice, for PEP 562 and for static tools: the
    two lists agree, and every name resolves."""
    source = Path(nj.__file__).read_text()
    block = next(
        node
        for node in ast.walk(ast.parse(source))
        if isinstance(node, ast.If) and ast.unparse(node.test) == "TYPE_CHECKING"
    )
    static: dict[str, list[str]] = {}
    for node in block.body:
        assert all(alias.asname == alias.name for alias in node.names)  # `X as X`: a re-export
        static.setdefault(node.module, []).extend(alias.name for alias in node.names)
    assert {m: sorted(n) for m, n in static.items()} == {m: sorted(n) for m, n in nj._EXPORTS.items()}
    for name in nj.__all__:
        assert getattr(nj, name) is getattr(importlib.import_module(f"needlejax.{nj._MODULE_OF[name]}"), name)
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        nj.nothing  # noqa: B018


def test_importing_the_package_and_the_command_loads_no_jax():
    code = "import sys, needlejax, needlejax.cli; print(sorted(m for m in ('jax', 'numpy', 'equinox') if m in sys.modules))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_the_package_reexports_the_api_and_a_version():
    public = [name for name in dir(nj) if not name.startswith("_")]
    for name in (
        "PeriodicStretch",
        "Needle",
        "AbstractNeedle",
        "simulate",
        "plan",
        "PlanningProblem",
        "Status",
        "Stop",
    ):
        assert name in public
    assert nj.__version__
