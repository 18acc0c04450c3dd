"""Would `jax.export` artifacts and JAX's persistent cache serve a warm command as fast as
the command's own pickled executables (`needlejax/runs/_executables.py`)? The 2D aim's solve
(`scenarios/optimize_aim.toml`), each way in fresh processes after one that fills the caches:

- `trace`: traced and lowered, compiled from JAX's persistent cache (no executables);
- `pickled`: the command's executable read back (nothing traced);
- `exported`: a `jax.export` artifact deserialised and called, its compilation answered by
  JAX's cache. Serialising one needs the `flatbuffers` package (not a needlejax dependency),
  and the LAPACK calls of Levenberg-Marquardt's QR need export's custom-call checks off.

    python benchmarks/warm_formats.py          # about a minute
"""

import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHILD = r"""
import json, os, sys, time
from pathlib import Path

MODE, CACHE = sys.argv[1], Path(sys.argv[2])
os.environ.setdefault("EQX_ON_ERROR", "nan")
start = time.perf_counter()
import jax
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", str(CACHE / "jax"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
import equinox as eqx
import jax.numpy as jnp
from needlejax import scenario
from needlejax.runs import _optimize as ro, _executables, _compiled

s = scenario.load(sys.argv[3])
settings = s.optimize_settings()
psi, needle, controls, entry, t0 = s.problem()
import needlejax as nj
base = nj.Insertion(entry, jnp.asarray(t0, float), controls)
objective = nj.Objective(center=jnp.asarray(s.target_center()))
freedom = ro._freedom(settings, settings["free"])
key = jax.random.key(settings["seed"])
options = {"starts": settings["starts"], "steps": settings["steps"], "until": ro._until(settings)} | ro._optimizer(settings)
solver = ro.optimize_solver(settings["starts"])
arguments = (psi, needle, base, objective, freedom)
imported = time.perf_counter() - start
t = time.perf_counter()
if MODE == "trace":  # tracing + lowering, compile from JAX's cache
    out = ro._optimize(*arguments, key=key, solver=solver, **options)
elif MODE == "pickled":
    _executables.use_executable_cache(CACHE / "executables")
    executable, _ = _compiled.compiled(ro._optimize, *arguments, key=key, solver=solver, **options)
    out = executable(*arguments, key=key, solver=solver, **options)
elif MODE in ("export", "exported"):
    leaves = _executables._arrays(arguments, {"key": key})
    skeleton = []
    flat = _executables._flat(lambda *a, key: ro._optimize(*a, key=key, solver=solver, **options), arguments, {"key": key}, skeleton)
    path = CACHE / "aim.exported"
    if MODE == "export":
        targets = ["lapack_dgeqrf_ffi", "lapack_dormqr_ffi", "lapack_dorgqr_ffi", "lapack_dgeqp3_ffi", "lapack_dtrsm_ffi", "blas_dtrsm_ffi"]
        checks = [jax.export.DisabledSafetyCheck.custom_call(t) for t in targets]
        exported = jax.export.export(jax.jit(flat), disabled_checks=checks)(*leaves)
        path.write_bytes(exported.serialize())
        out = exported.call(*leaves)
    else:
        exported = jax.export.deserialize(bytearray(path.read_bytes()))
        out = jax.jit(exported.call)(*leaves)
jax.block_until_ready(out)
print(json.dumps({"mode": MODE, "import_s": round(imported, 2), "solve_s": round(time.perf_counter() - t, 2)}))
"""


def _run(mode: str, cache: str) -> dict | str:
    result = subprocess.run(
        [sys.executable, "-c", CHILD, mode, cache, str(ROOT / "scenarios" / "optimize_aim.toml")],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    if result.returncode != 0:
        return result.stderr.strip().splitlines()[-1]
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> None:
    with tempfile.TemporaryDirectory() as cache:
        for mode in ("trace", "pickled", "export"):  # fill each cache once
            filled = _run(mode, cache)
            if isinstance(filled, str):
                print(f"{mode}: {filled}")
        print(
            f"{'round':<6} {'trace s':>8} {'pickled s':>10} {'exported s':>11}   (the solve's first call, warm caches)"
        )
        for round_ in range(3):
            row = [_run(mode, cache) for mode in ("trace", "pickled", "exported")]
            cells = [f"{r['solve_s']:.2f}" if isinstance(r, dict) else "n/a" for r in row]
            print(f"{round_ + 1:<6} {cells[0]:>8} {cells[1]:>10} {cells[2]:>11}")


if __name__ == "__main__":
    main()
