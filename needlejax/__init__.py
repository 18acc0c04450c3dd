"""needlejax: bevel-tip needle insertion in moving tissue, in JAX.

Tissue maps are `equinox.Module`s (or plain functions `psi(p, t)`); the motion model is
derived from them by autodiff; rollouts are batched with `vmap` and differentiable end to
end; planning problems are pytrees, so one `vmap` plans many.

The public names are listed once, in `__init__.pyi`; each is loaded on first use (PEP 562),
so `import needlejax` and the command's `--help` do not import JAX. `dir(needlejax)` lists
them all. The planar model is also `needlejax.planar`, the spatial one `needlejax.spatial`,
with the same names; the parts a user reaches for less often live in the documented
submodules `needlejax.geometry`, `needlejax.planning`, `needlejax.optimize` and
`needlejax.uncertainty`.
"""

import importlib
import importlib.metadata
from pathlib import Path

from ._stub import read_stub

_EXPORTS = read_stub(Path(__file__).parent / "__init__.pyi")
__all__ = sorted(_EXPORTS)

try:
    __version__ = importlib.metadata.version("needlejax")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0"


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'needlejax' has no attribute {name!r}")
    module, attribute = _EXPORTS[name]
    if module == ".":  # a public submodule (`from . import geometry`)
        value = importlib.import_module(f".{attribute}", __name__)
        globals()[name] = value
        return value
    package = importlib.import_module(module, __name__)
    # A submodule (`planar`) is an attribute of its package only once imported.
    value = (
        getattr(package, attribute)
        if hasattr(package, attribute)
        else importlib.import_module(f"{module}.{attribute}", __name__)
    )
    globals()[name] = value  # once loaded, a plain attribute
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
