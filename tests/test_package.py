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

PACKAGE = Path(__file__).resolve().parent.parent / "needlejax"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


# Every module, private ones too (their public names are the package's), found rather than
# listed: a new module is checked the day it lands.
MODULES = sorted(_module_name(path) for path in PACKAGE.rglob("*.py") if path.stem != "__main__")


def _fresh_python(code: str, timeout: float) -> str:
    """What `code` prints in a new interpreter, which must exit cleanly."""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_import_changes_no_global_configuration():
    code = (
        "import jax, matplotlib; x64, backend = jax.config.jax_enable_x64, matplotlib.get_backend()\n"
        "import needlejax, needlejax.plotting\n"
        "assert (jax.config.jax_enable_x64, matplotlib.get_backend()) == (x64, backend)\n"
        "print(x64)"
    )
    assert _fresh_python(code, timeout=300).strip() == "False"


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


def test_the_stub_is_the_one_list_of_exports():
    """`__init__.pyi` lists each public name once, as `from .x import y as y`; the lazy loader
    serves exactly those names, each the object its module holds."""
    stub = ast.parse((PACKAGE / "__init__.pyi").read_text())
    imports = [node for node in stub.body if isinstance(node, ast.ImportFrom)]
    names = [alias.asname for node in imports for alias in node.names]
    assert all(alias.asname == alias.name for node in imports for alias in node.names)  # a re-export
    assert len(names) == len(set(names)) and sorted(names) == nj.__all__
    for node in imports:
        module = importlib.import_module("." * node.level + (node.module or ""), "needlejax")
        for alias in node.names:
            expected = getattr(module, alias.name, None) or importlib.import_module(f"{module.__name__}.{alias.name}")
            assert getattr(nj, alias.name) is expected
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        nj.nothing  # noqa: B018


@pytest.mark.parametrize(
    "old",
    ["Identity3", "Scale3", "PeriodicStretch3", "Needle3", "Controls3", "controls3", "Trajectory3", "entry_state"],
)
def test_old_names_are_gone(old):
    """A 0.x package that has had no release keeps no deprecated aliases (`docs/api.md`,
    "Renamed", says what replaced each)."""
    with pytest.raises(AttributeError, match=f"no attribute '{old}'"):
        getattr(nj, old)
    assert old not in nj.__all__ and old in (PACKAGE.parent / "docs" / "api.md").read_text()


def test_the_planar_and_spatial_models_share_their_names():
    shared = ("Needle", "Controls", "controls", "Trajectory", "describe")
    assert set(shared) <= set(nj.planar.__all__) & set(nj.spatial.__all__)
    for module in (nj.planar, nj.spatial):  # each listed name documented in docs/api.md
        text = (PACKAGE.parent / "docs" / "api.md").read_text()
        for name in module.__all__:
            assert re.search(rf"^::: needlejax\.({module.__name__.rsplit('.', 1)[1]}\.)?{name}$", text, re.M), name
    for name in shared:
        assert getattr(nj.planar, name) is not getattr(nj.spatial, name)
    assert nj.Needle is nj.planar.Needle and nj.Trajectory is nj.planar.Trajectory
    assert set(nj.planar.Trajectory._fields) & set(nj.spatial.Trajectory._fields) >= {
        "t", "canonical", "real", "control", "valid", "status", "insertion_length", "body",
    }  # fmt: skip


# The layers, lowest first: each imports only from its own and those below it.
LAYERS = {"library": 0, "scenario": 1, "plotting": 1, "runs": 2, "cli": 3}


def _layer(module: str) -> str:
    """`needlejax.runs._plan` -> `runs`; `__main__` is the command line's; every other
    top-level module is the library."""
    part = module.split(".")[1] if "." in module else "library"
    part = "cli" if part == "__main__" else part
    return part if part in LAYERS else "library"


def _family(module: str) -> str:
    """The unit that owns its private names: a top-level module or a subpackage
    (`needlejax._planning.rrt` -> `needlejax._planning`, `needlejax._tissue` itself); the
    package's own `__init__` is a family of its own."""
    return ".".join(module.split(".")[:2])


def _imports(path: Path):
    """`(imported module, names, at module level)` for every needlejax import in a file."""
    module = _module_name(path)
    package = module if path.stem == "__init__" else module.rpartition(".")[0]
    tree = ast.parse(path.read_text())
    top = {id(node) for node in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level > 0:
            base = package.split(".")[: len(package.split(".")) - node.level + 1]
            target = ".".join(base + ([node.module] if node.module else []))
            yield target, [alias.name for alias in node.names], id(node) in top
        elif isinstance(node, ast.Import) or (isinstance(node, ast.ImportFrom) and node.level == 0):
            names = [node.module] if isinstance(node, ast.ImportFrom) else [a.name for a in node.names]
            if any(name.startswith("needlejax") for name in names):
                yield names[0], [], id(node) in top


def test_the_layers_import_downwards_only_and_by_public_names():
    """library <- scenario, plotting <- runs <- command line, as `docs/architecture.md` draws
    it. Across families (each top-level module and each subpackage, `_family`) a module
    imports public names only, and an upper layer (scenario, plotting, runs) only through its
    package."""
    problems = []
    for path in PACKAGE.rglob("*.py"):
        module = _module_name(path)
        for target, names, _ in _imports(path):
            here, there = _layer(module), _layer(target)
            if LAYERS[there] > LAYERS[here] or (here != there and LAYERS[there] == LAYERS[here]):
                problems.append(f"{module} imports {target} (a layer above or beside it)")
            if _family(module) != _family(target):
                problems += [f"{module} imports the private name {target}.{n}" for n in names if n.startswith("_")]
            if here != there and there != "library" and target != f"needlejax.{there}":
                problems.append(f"{module} imports {target}: import from needlejax.{there}")
    assert problems == []


def test_the_family_check_catches_a_private_name_across_library_families(tmp_path, monkeypatch):
    fake = tmp_path / "needlejax"
    (fake / "_planning").mkdir(parents=True)
    (fake / "_planning" / "__init__.py").write_text("")
    (fake / "_planning" / "rrt.py").write_text("from .problem import _private\nfrom .._rollout import _checked\n")
    (fake / "_planning" / "problem.py").write_text("_private = 1\n")
    (fake / "_rollout.py").write_text("_checked = 1\n")
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", fake)
    with pytest.raises(AssertionError, match="imports the private name needlejax._rollout._checked") as caught:
        test_the_layers_import_downwards_only_and_by_public_names()
    assert "problem._private" not in str(caught.value)  # the same family: allowed


def test_no_import_cycle_even_through_function_local_imports():
    graph: dict[str, set[str]] = {}
    modules = {_module_name(path): path for path in PACKAGE.rglob("*.py")}
    for module, path in modules.items():
        for target, names, _ in _imports(path):
            # `from .x import y` may name a submodule y
            targets = {f"{target}.{n}" for n in names if f"{target}.{n}" in modules} or {target}
            graph.setdefault(module, set()).update(t for t in targets if t in modules and t != "needlejax")
    state: dict[str, int] = {}

    def visit(node, trail):
        if state.get(node) == 1:
            raise AssertionError("import cycle: " + " -> ".join(trail[trail.index(node) :] + [node]))
        if state.get(node) == 2:
            return
        state[node] = 1
        for child in sorted(graph.get(node, ())):
            if child != node and not (node.startswith(child + ".") or child.startswith(node + ".")):
                visit(child, trail + [node])
        state[node] = 2

    for module in sorted(modules):
        visit(module, [])


def test_the_layer_check_catches_an_upward_import(tmp_path, monkeypatch):
    fake = tmp_path / "needlejax"
    (fake / "runs").mkdir(parents=True)
    (fake / "_geometry.py").write_text("from .runs._io import floats\n")
    (fake / "runs" / "__init__.py").write_text("")
    (fake / "runs" / "_io.py").write_text("")
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", fake)
    with pytest.raises(AssertionError, match="needlejax._geometry imports needlejax.runs._io"):
        test_the_layers_import_downwards_only_and_by_public_names()


# What manages the process, allowed only in `runs/` and `cli.py`: a library function is a
# function a notebook can put under its own `jit`, `vmap` and `grad`.
PROCESS_MACHINERY = {
    "signal": "a signal handler", "threading": "a thread", "gc": "the garbage collector",
    "concurrent": "a thread pool", "pickle": "a disk cache", "tempfile": "temporary files",
}  # fmt: skip


def _process_machinery(path: Path) -> list[str]:
    """What `path` imports or calls of `PROCESS_MACHINERY`, `os._exit` and wall clocks."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        found += [
            f"imports {n} ({PROCESS_MACHINERY[n.split('.')[0]]})" for n in names if n.split(".")[0] in PROCESS_MACHINERY
        ]
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            if (node.value.id, node.attr) in {("os", "_exit"), ("time", "perf_counter"), ("time", "time")}:
                found.append(f"calls {node.value.id}.{node.attr}")
    return found


def test_only_the_runners_and_the_command_manage_the_process():
    problems = [
        f"{_module_name(path)} {what}"
        for path in sorted(PACKAGE.rglob("*.py"))
        if path.relative_to(PACKAGE).parts[0] not in ("runs", "cli.py", "__main__.py")
        for what in _process_machinery(path)
    ]
    assert problems == []


def test_the_process_check_catches_a_thread_and_a_clock(tmp_path):
    path = tmp_path / "module.py"
    path.write_text("import threading\nimport time\nstart = time.perf_counter()\n")
    assert _process_machinery(path) == ["imports threading (a thread)", "calls time.perf_counter"]


def test_importing_the_package_and_the_command_loads_no_jax():
    code = "import sys, needlejax, needlejax.cli; print(sorted(m for m in ('jax', 'numpy', 'equinox') if m in sys.modules))"
    assert _fresh_python(code, timeout=120).strip() == "[]"


def test_the_solvers_libraries_load_where_first_used():
    # A warm command reads its executables and traces nothing (tests/test_executables.py):
    # importing every module, or making an Adaptive solver, needs no diffrax, optimistix or optax.
    code = (
        f"import importlib, sys; [importlib.import_module(m) for m in {MODULES!r}]\n"
        "import needlejax as nj; solver = nj.Adaptive()\n"
        "libraries = ('diffrax', 'optimistix', 'optax', 'lineax')\n"
        "print(sorted(m for m in libraries if m in sys.modules))\n"
        "print(type(solver.for_mode('forward').adjoint).__name__, solver.for_mode('forward').for_mode('reverse').adjoint)"
    )
    assert _fresh_python(code, timeout=300).split("\n")[:2] == ["[]", "ForwardMode None"]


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


def test_the_api_reference_lists_every_export_once():
    """`docs/api.md` renders objects, not modules: each public name once, none that is gone."""
    text = (PACKAGE.parent / "docs" / "api.md").read_text()
    listed = re.findall(r"^::: needlejax\.(\w+)$", text, re.M)
    assert len(listed) == len(set(listed))
    assert set(listed) == set(nj.__all__) - {"planar", "spatial", *SUBMODULES}
    for name in SUBMODULES:
        inside = re.findall(rf"^::: needlejax\.{name}\.(\w+)$", text, re.M)
        assert len(inside) == len(set(inside)) and set(inside) == set(getattr(nj, name).__all__), name


SUBMODULES = ("geometry", "images", "optimize", "planning", "uncertainty")


def test_a_user_holds_the_api_in_mind():
    """At most 80 top-level names; the rest in the documented submodules, each name in one
    place (a submodule repeats no top-level name), none with a dimension suffix."""
    assert len(nj.__all__) <= 80
    for name in SUBMODULES:
        module = getattr(nj, name)
        assert module.__doc__ and set(module.__all__).isdisjoint(nj.__all__), name
        assert all(hasattr(module, n) for n in module.__all__)
    everything = [*nj.__all__, *(n for m in SUBMODULES for n in getattr(nj, m).__all__)]
    # (`final_distance_squared` is squared, not planar; RK4 is the method's name.)
    assert not [n for n in everything if re.search(r"([23]|[23][dD])$", n) and n != "final_distance_squared"]


def test_plotting_mirrors_the_models_and_shadows_no_library_name():
    """`plotting.planar` and `plotting.spatial` draw a rollout under the same names, with the
    trajectory first; no figure function is named as a library function that returns arrays."""
    from needlejax import plotting

    shared = set(plotting.planar.__all__) & set(plotting.spatial.__all__)
    assert {"tip_trace", "body_figure", "curvature_figure", "animated", "save_simulation", "pauses"} <= shared
    for name in shared:
        planar, spatial = (inspect.signature(getattr(m, name)) for m in (plotting.planar, plotting.spatial))
        positional = [
            [p.name for p in s.parameters.values() if p.kind == p.POSITIONAL_OR_KEYWORD][:2] for s in (planar, spatial)
        ]
        assert positional[0] == positional[1], name
    figures = {n for n in dir(plotting) if inspect.isfunction(getattr(plotting, n)) and not n.startswith("_")}
    assert "tree_figure" in figures and (figures | shared).isdisjoint(nj.__all__)
