"""Executables kept on disk between processes, so that a warm `needlejax` command neither
traces nor compiles.

JAX's persistent compilation cache is keyed by the lowered program, so each new process
still traces and lowers every function before the cache can answer: 2.4 s of a warm 2D aim's
5 s, 6 s in 3D. This cache is keyed by what determines the program instead:

- the function, a module-level function of needlejax;
- the pytree of its arguments, each array replaced by its shape, dtype and weak type, and
  every other value kept (static fields included);
- JAX's settings, `EQX_ON_ERROR`, `XLA_FLAGS`, the devices, the versions of JAX and the
  libraries it is built on, and a digest of needlejax's own source files.

A key is only formed when all of that is stable across processes. Every class, function
and object it holds must come from needlejax or a library it is built on (not a user's
map, closure or lambda, whose code may change between processes under the same name), and
no array may be sharded. Anything else compiles as before. A file that cannot be read is
compiled again and rewritten. Only the command turns this cache on (`use_executable_cache`);
the library never touches the disk by itself.
"""

import hashlib
import importlib.metadata
import io
import logging
import os
import pickle
import sys
import threading
import time
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import serialize_executable

from ._files import write_atomically

_DIRECTORY: Path | None = None
_LIBRARIES = ("jax", "jaxlib", "equinox", "diffrax", "optimistix", "lineax", "optax", "jaxtyping")
_TRUSTED = ("needlejax", *_LIBRARIES, "numpy", "builtins", "collections", "enum", "functools", "types")
_SETTINGS_KEY = None


def use_executable_cache(directory: str | os.PathLike | None) -> None:
    """Keep the executables `compiled` makes in `directory`, and read them from it (`None`:
    neither). The command calls this beside JAX's persistent cache.

    Args:
        directory: a folder (made when first written), or `None`.
    """
    global _DIRECTORY
    _DIRECTORY = None if directory is None else Path(directory)


class _Unstable(Exception):
    """Something in a key that another process could not be trusted to mean alike."""


class _Array:
    """Where an array was: the placeholder in an output's skeleton (pickled by reference)."""


def _trusted(module: str | None) -> bool:
    return module is not None and module.split(".")[0] in _TRUSTED


class _KeyPickler(pickle.Pickler):
    """`pickle`, refusing what is not the same thing in another process: a class or
    function from outside the trusted libraries, one defined in a function, and any
    instance of an untrusted class."""

    def reducer_override(self, obj):
        if isinstance(obj, type | types.FunctionType | types.BuiltinFunctionType):
            if not _trusted(obj.__module__) or "<" in obj.__qualname__:
                raise _Unstable(f"{obj.__module__}.{obj.__qualname__}")
        elif isinstance(obj, jax.Array):
            raise _Unstable("an array")
        elif not _trusted(type(obj).__module__):
            raise _Unstable(type(obj).__qualname__)
        return NotImplemented


def _dumps(value: Any) -> bytes:
    with io.BytesIO() as file:
        _KeyPickler(file, protocol=5).dump(value)
        return file.getvalue()


def _source_digest() -> str:
    """A digest of every source file of needlejax: any edit makes new keys."""
    root = Path(__file__).parent.parent  # the package, not just `runs`
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _cpu() -> str:
    """The host CPU's model and feature flags (`/proc/cpuinfo`), or the platform's name: an
    executable compiled for one CPU's instructions may crash another."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        import platform

        return f"{platform.machine()} {platform.processor()}"
    wanted = ("model name", "flags", "Features", "CPU implementer", "CPU part")
    lines = {line.split(":", 1)[0].strip(): line for line in text.splitlines() if ":" in line}
    return hashlib.sha256("\n".join(lines.get(name, "") for name in wanted).encode()).hexdigest()


def _versions() -> list:
    versions = []
    for name in _LIBRARIES:
        try:
            versions.append((name, importlib.metadata.version(name)))
        except importlib.metadata.PackageNotFoundError:
            versions.append((name, None))
    return versions


def _settings() -> bytes:
    """What else a program depends on, the constant part computed once a process."""
    global _SETTINGS_KEY
    if _SETTINGS_KEY is None:
        _SETTINGS_KEY = repr((sys.version, _versions(), _source_digest(), _cpu())).encode()
    config = sorted(
        (name, repr(value))
        for name, value in jax.config.values.items()
        if isinstance(value, bool | int | float | str | type(None))
    )
    devices = [(d.platform, d.device_kind, d.id) for d in jax.devices()]
    environment = [os.environ.get(name) for name in ("EQX_ON_ERROR", "XLA_FLAGS")]
    return _SETTINGS_KEY + repr((config, devices, environment, jax.process_count())).encode()


def _described(x: Any) -> Any:
    """An array as what its executable depends on; anything else as itself."""
    if not eqx.is_array(x):
        return x
    sharding = getattr(x, "sharding", None)
    if isinstance(x, jax.Array) and x.committed and len(sharding.device_set) > 1:
        raise _Unstable("a sharded array")
    return ("array", tuple(x.shape), str(x.dtype), bool(getattr(x, "weak_type", False)))


def executable_key(function: Callable, args: tuple, kwargs: dict) -> str | None:
    """The name of `function`'s executable for these arguments in the cache.

    Args:
        function: an `eqx.filter_jit`-wrapped function.
        args: its arguments.
        kwargs: its keyword arguments.

    Returns:
        A hex digest; `None` when the cache is off, or some part of the arguments is not
        stable across processes.
    """
    return None if _DIRECTORY is None else _key(function, args, kwargs)


def _key(function: Callable, args: tuple, kwargs: dict) -> str | None:
    """The file name of `function`'s executable for these arguments, or `None` when some
    part of them is not stable across processes."""
    target = getattr(function, "__wrapped__", function)
    module, name = getattr(target, "__module__", None), getattr(target, "__qualname__", "<")
    if not (module or "").startswith("needlejax") or "<" in name:
        return None
    try:
        description = _dumps((module, name, jax.tree.map(_described, (args, kwargs))))
    except (_Unstable, pickle.PicklingError, TypeError, AttributeError):
        return None
    return hashlib.sha256(description + _settings()).hexdigest()


class Loaded:
    """An executable of one flat function (arrays in, arrays out), called as the function it
    was compiled from: with the same arguments, giving outputs of the same structure."""

    def __init__(self, executable: Any, skeleton: Any):
        self.executable, self.skeleton = executable, skeleton

    def __call__(self, *args, **kwargs):
        outputs = iter(self.executable(*_arrays(args, kwargs)))
        return jax.tree.map(lambda x: next(outputs) if x is _Array else x, self.skeleton)


def _arrays(args: tuple, kwargs: dict) -> list:
    """The arrays among the arguments, in order: what the flat function takes."""
    return jax.tree.leaves(eqx.filter((args, kwargs), eqx.is_array))


def _flat(function: Callable, args: tuple, kwargs: dict, skeleton: list) -> Callable:
    """`function` as a function of its arrays alone, returning its output's arrays; its
    output's structure, with `_Array` where each array goes, is put in `skeleton` as it is
    traced."""
    dynamic, static = eqx.partition((args, kwargs), eqx.is_array)
    treedef = jax.tree.structure(dynamic)

    def flat(*leaves):
        given_args, given_kwargs = eqx.combine(jax.tree.unflatten(treedef, leaves), static)
        out = function(*given_args, **given_kwargs)
        skeleton.append(jax.tree.map(lambda x: _Array if eqx.is_array(x) else x, out))
        return jax.tree.leaves(eqx.filter(out, eqx.is_array))

    return flat


# XLA:CPU serialises an executable it read from JAX's persistent cache without its code (run
# from disk later, it fails with "Function ... not found"), so the executables written here
# must be compiled afresh. They are compiled under an option that leaves the program alone
# but keys JAX's cache apart; should JAX's cache answer all the same (its log names the hit:
# this file was lost, or never written), once more under a value of an inert debugging
# option that no earlier compilation used.
_FRESH = {"xla_embed_ir_in_executable": False}
_UNIQUE = "xla_debug_buffer_assignment_show_max"  # how many buffers a debug dump lists


class _Hits(logging.Handler):
    """The modules JAX's persistent cache answered, from its log."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.modules: set[str] = set()

    def emit(self, record: logging.LogRecord) -> None:
        message = record.msg
        if isinstance(message, str) and message.startswith("Persistent compilation cache hit") and record.args:
            self.modules.add(str(record.args[0]))


_HITS: _Hits | None = None
_HITS_LOCK = threading.Lock()  # the command compiles on two threads at once


def _hits() -> _Hits:
    """The handler, on JAX's compiler logger (once a process; it logs hits at DEBUG)."""
    global _HITS
    with _HITS_LOCK:
        if _HITS is None:
            _HITS = _Hits()
            logger = logging.getLogger("jax._src.compiler")
            logger.addHandler(_HITS)
            if logger.getEffectiveLevel() > logging.DEBUG:
                logger.setLevel(logging.DEBUG)
    return _HITS


_CUSTOM_CALLS_READY = False


def _initialize_custom_calls() -> None:
    """Load LAPACK's kernels (0.1 s, from SciPy), which jaxlib binds only as it lowers a
    call of one, all at once: an executable read from disk is lowered by no one, and would
    call null pointers."""
    global _CUSTOM_CALLS_READY
    if _CUSTOM_CALLS_READY:
        return
    try:
        from jaxlib import lapack

        lapack.prepare_lapack_call("geqrf_ffi", np.float64)  # what lowering a QR calls
    except (ImportError, AttributeError):  # another jaxlib: lower one (0.2 s), compiling nothing
        jax.jit(jnp.linalg.qr).lower(np.eye(2))
    _CUSTOM_CALLS_READY = True


_MAGIC = b"needlejax-executable-1\n"
"""A cache file: this line, the payload's length (8 bytes) and SHA-256 (32), the payload."""


def _framed(data: bytes) -> bytes:
    return _MAGIC + len(data).to_bytes(8, "little") + hashlib.sha256(data).digest() + data


def _unframed(blob: bytes) -> bytes | None:
    """The payload of a cache file, or `None` when it is not one whole: truncated, zeroed,
    corrupted, or written by another format. Checked before anything is unpickled or handed
    to XLA, whose deserialiser does not survive a damaged executable."""
    head = len(_MAGIC) + 8 + 32
    if len(blob) < head or not blob.startswith(_MAGIC):
        return None
    size = int.from_bytes(blob[len(_MAGIC) : len(_MAGIC) + 8], "little")
    data = blob[head:]
    if len(data) != size or hashlib.sha256(data).digest() != blob[len(_MAGIC) + 8 : head]:
        return None
    return data


def _discard(path: Path, why: str) -> None:
    """Delete a cache file that cannot be used, saying so in one line."""
    print(f"needlejax: the cached executable {path.name[:16]}… is {why}: compiling it again", file=sys.stderr)
    try:
        path.unlink()
    except OSError:
        pass


def stored(key: str) -> bool:
    """Whether the cache holds an executable under `key` (`executable_key`).

    Args:
        key: an executable's key.

    Returns:
        Whether its file exists (it may still prove unreadable).
    """
    return _DIRECTORY is not None and (_DIRECTORY / f"{key}.executable").exists()


def load_or_compile(function: Callable, args: tuple, kwargs: dict, compile: Callable, key: str) -> "Loaded":
    """`function`'s executable for these arguments: read from the cache when it holds one,
    else made by `compile` and written to it.

    Args:
        function: an `eqx.filter_jit`-wrapped function.
        args: its arguments.
        kwargs: its keyword arguments.
        compile: `compile(lowered, compiler_options)`, how the caller compiles a
            `jax.stages.Lowered` (interruptibly).
        key: `executable_key(function, args, kwargs)`, not `None`.

    Returns:
        A callable taking the same arguments as `function`.
    """
    path, leaves = _DIRECTORY / f"{key}.executable", _arrays(args, kwargs)
    if stored(key):
        try:
            data = _unframed(path.read_bytes())
        except OSError:
            data = None
        if data is None:
            _discard(path, "damaged (truncated, zeroed or corrupted)")
        else:
            try:
                payload, skeleton, lapack = pickle.loads(data)
                if lapack:
                    _initialize_custom_calls()
                in_tree = jax.tree.structure(((0,) * len(leaves), {}))
                out_tree = jax.tree.structure([0] * sum(x is _Array for x in jax.tree.leaves(skeleton)))
                return Loaded(serialize_executable.deserialize_and_load(payload, in_tree, out_tree), skeleton)
            except Exception:  # whole, but not loadable here (another build): compile it again
                _discard(path, "not loadable here")
    skeleton = []
    flat = _flat(function, args, kwargs, skeleton)
    flat.__name__ = f"needlejax_{key[:32]}"  # the module's name in JAX's log
    module, hits, lowered = f"jit_{flat.__name__}", _hits(), jax.jit(flat).lower(*leaves)
    executable = compile(lowered, _FRESH)
    if module in hits.modules:  # read from JAX's cache: not serialisable whole
        hits.modules.discard(module)
        executable = compile(lowered, {**_FRESH, _UNIQUE: 10**6 + time.time_ns() % 10**9})
        if module in hits.modules:
            return Loaded(executable, skeleton[0])
    try:
        payload, _, _ = serialize_executable.serialize(executable)
        lapack = "lapack" in lowered.as_text()  # binding its kernels costs 0.1 s: only if called
        data = _dumps((payload, skeleton[0], lapack))  # nothing a later process could misread
        write_atomically(path, lambda temporary: temporary.write_bytes(_framed(data)), durable=True)
    except Exception:  # not serialisable (a host callback), or the disk refuses: just use it
        pass
    return Loaded(executable, skeleton[0])
