"""The `needlejax` command (shared/design/interface.md): `simulate` and `plan` a scenario file."""

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from .scenario import Scenario, ScenarioError, load

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT = 0, 1, 2


class CommandError(Exception):
    """A failure the user must see: a one-line message, a status and an exit code."""

    def __init__(self, message: str, status: str = "error", code: int = EXIT_BAD_INPUT):
        super().__init__(message)
        self.status, self.code = status, code


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("scenario", help="scenario file (TOML)")
    common.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a scalar by dotted path"
    )
    common.add_argument("--json", action="store_true", help="print exactly one JSON object on standard output")
    parser = argparse.ArgumentParser(prog="needlejax", description="Bevel-tip needle insertion in moving tissue.")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    simulate = commands.add_parser("simulate", parents=[common], help="roll out a scenario's [insertion]")
    simulate.add_argument(
        "--grad", action="append", default=[], metavar="KEY", help="derivative of the final configurations by KEY"
    )
    simulate.add_argument(
        "--sweep", action="append", default=[], metavar="KEY=START:STOP:N", help="batch over a grid (several: product)"
    )
    simulate.add_argument("--out", metavar="DIR", help="write figures and result.json (sweep: sweep.npz) there")
    plan = commands.add_parser(
        "plan", parents=[common], help="plan an insertion to [target] around [workspace] obstacles"
    )
    plan.add_argument(
        "--out", metavar="DIR", help="write the tree, real-space snapshots, an animation and plan.json there"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    import jax  # after argument parsing: `--help` stays fast

    jax.config.update("jax_enable_x64", True)
    try:
        scenario = load(args.scenario, args.set)
        if args.command == "simulate":
            result = _sweep(scenario, args) if args.sweep else _simulate(scenario, args)
        else:
            result = _plan(scenario, args)
    except (ScenarioError, CommandError) as error:
        status = getattr(error, "status", "error")
        code = getattr(error, "code", EXIT_BAD_INPUT)
        message = str(error)
        print(f"needlejax: {message}", file=sys.stderr)
        if args.json:
            print(json.dumps({"status": status, "error": message}))
        return code
    _print(result, args.json)
    return EXIT_FAILURE if result["status"] in ("max_steps", "solver_failed") else EXIT_OK


def _print(result: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(result))
        return
    for key, value in result.items():
        print(f"{key}: {json.dumps(value)}")


def _headless() -> None:
    """Files only, no windows: the command line, not the library, chooses the backend."""
    import matplotlib

    matplotlib.use("Agg")


def _floats(array) -> list[float]:
    return [float(x) for x in np.asarray(array).reshape(-1)]


def _simulate(scenario: Scenario, args) -> dict:
    import jax
    import jax.numpy as jnp

    from .rollout import Status, simulate, simulate_endpoint

    scenario.require("needle", "tissue", "entry", "insertion")
    for key in args.grad:
        scenario.check_parameter(key)
    solver = scenario.solver()
    base = {key: jnp.asarray(value) for key, value in scenario.parameters().items()}

    def run(values):
        psi, needle, ctrl, entry, t0 = scenario.problem(values)
        return simulate(psi, needle, ctrl, entry, t0, solver=solver)

    trajectory = jax.jit(run)(base)
    status = Status(int(trajectory.status)).name
    t_end, canonical = float(trajectory.t[-1]), _floats(trajectory.canonical[-1])
    if status == "singular_map":
        raise CommandError(
            f"{scenario.source}: tissue: the map is singular or orientation-reversing (det J <= 0) "
            f"at t = {t_end:.6g} s, canonical point ({canonical[0]:.6g}, {canonical[1]:.6g})",
            status="singular_map",
        )
    result = {
        "status": status,
        "t": t_end,
        "canonical": canonical,
        "real": _floats(trajectory.real[-1]),
        "insertion_length": float(trajectory.insertion_length[-1]),
    }
    if args.grad:

        def ends(selected):
            psi, needle, ctrl, entry, t0 = scenario.problem({**base, **selected})
            end = simulate_endpoint(psi, needle, ctrl, entry, t0, solver=solver)
            return {"real": end.real, "canonical": end.canonical}

        jacobian = jax.jit(jax.jacrev(ends))({key: base[key] for key in args.grad})
        result["grad"] = {
            key: {space: _floats(jacobian[space][key]) for space in ("real", "canonical")} for key in args.grad
        }
    if args.out:
        _headless()
        from .plotting import save_simulation

        save_simulation(trajectory, float(base["needle.speed"]), args.out)
        (Path(args.out) / "result.json").write_text(json.dumps(result, indent=2))
    return result


def _parse_sweep(scenario: Scenario, text: str) -> tuple[str, np.ndarray]:
    key, sep, spec = text.partition("=")
    parts = spec.split(":")
    if not sep or len(parts) != 3:
        raise CommandError(f"--sweep {text}: expected KEY=START:STOP:N")
    scenario.check_parameter(key)
    try:
        start, stop, count = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise CommandError(f"--sweep {text}: START and STOP must be numbers and N an integer") from None
    if count < 1 or not (math.isfinite(start) and math.isfinite(stop)):
        raise CommandError(f"--sweep {text}: N must be positive and START, STOP finite")
    return key, np.linspace(start, stop, count)


SWEEP_ROWS_PRINTED = 10_000


def _sweep(scenario: Scenario, args) -> dict:
    import jax
    import jax.numpy as jnp

    from .rollout import Status, simulate_endpoint

    scenario.require("needle", "tissue", "entry", "insertion")
    if args.grad:
        raise CommandError("--grad and --sweep cannot be combined")
    axes = [_parse_sweep(scenario, text) for text in args.sweep]
    keys = [key for key, _ in axes]
    if len(set(keys)) != len(keys):
        raise CommandError("--sweep: each KEY may be swept once")
    grid = np.meshgrid(*[values for _, values in axes], indexing="ij")  # row-major product
    columns = {key: jnp.asarray(values.reshape(-1)) for key, values in zip(keys, grid)}
    solver = scenario.solver(batch=True)
    base = scenario.parameters()

    def one(row):
        psi, needle, ctrl, entry, t0 = scenario.problem({**base, **row})
        return simulate_endpoint(psi, needle, ctrl, entry, t0, solver=solver)

    start = time.perf_counter()
    compiled = jax.jit(jax.vmap(one)).lower(columns).compile()
    compile_seconds = time.perf_counter() - start
    start = time.perf_counter()
    ends = jax.block_until_ready(compiled(columns))
    seconds = time.perf_counter() - start

    real, canonical, codes = np.asarray(ends.real), np.asarray(ends.canonical), np.asarray(ends.status)
    n = len(codes)
    names = np.asarray([status.name for status in Status])[codes]
    counts = {status.name: int(np.sum(codes == status)) for status in Status if np.any(codes == status)}
    ok = codes == Status.ok
    summary = {
        "real_min": _floats(real[ok].min(axis=0)) if ok.any() else None,
        "real_max": _floats(real[ok].max(axis=0)) if ok.any() else None,
    }
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        np.savez(
            out / "sweep.npz",
            real=real,
            canonical=canonical,
            status=names,
            **{k: np.asarray(v) for k, v in columns.items()},
        )
    elif n > SWEEP_ROWS_PRINTED:
        print(
            f"needlejax: {n} rows are more than {SWEEP_ROWS_PRINTED}: give --out DIR to get them in DIR/sweep.npz",
            file=sys.stderr,
        )
    return {
        "status": "ok",
        "n": n,
        "compile_seconds": compile_seconds,
        "seconds": seconds,
        "real": real.tolist() if n <= SWEEP_ROWS_PRINTED else None,
        "status_counts": counts,
        "summary": summary,
    }


class _ProgressBar:
    """`samples/budget` on standard error, redrawn in place; only on a terminal."""

    def __init__(self, budget: int, width: int = 30):
        self.budget, self.width = budget, width

    def __call__(self, drawn, nodes):
        done = int(drawn) / self.budget
        bar = "#" * int(self.width * done)
        print(
            f"\rplanning [{bar:<{self.width}}] {int(drawn)}/{self.budget} samples, {int(nodes)} nodes",
            end="",
            file=sys.stderr,
            flush=True,
        )


def _plan(scenario: Scenario, args) -> dict:
    import jax

    from .rrt import Stop, check_plan, plan

    problem = scenario.planning_problem()
    config = scenario.planner_config()
    progress = _ProgressBar(config.iterations) if sys.stderr.isatty() else None
    start = time.perf_counter()
    compiled = plan.lower(problem, config=config, on_step=progress).compile()
    compile_seconds = time.perf_counter() - start
    start = time.perf_counter()
    result = jax.block_until_ready(compiled(problem, config=config, on_step=progress))
    plan_seconds = time.perf_counter() - start
    if progress is not None:
        print(file=sys.stderr)
    tree, found = result.tree, bool(result.found)
    final_real = problem.needle.to_real(problem.tissue, result.final_canonical, result.reach_time)
    output = {
        "status": "found" if found else "not_found",
        "stop": Stop(int(tree.stop)).name,
        "controls": [[bevel, duration] for bevel, duration in result.segments()],
        "reach_time": float(result.reach_time) if found else None,
        "iterations": int(tree.drawn),
        "nodes": int(tree.count),
        "final_canonical": _floats(result.final_canonical) if found else None,
        "final_real": _floats(final_real) if found else None,
        "closest": float(tree.closest),
        "compile_seconds": compile_seconds,
        "plan_seconds": plan_seconds,
    }
    if found:
        check = check_plan(
            problem.tissue, problem.needle, result.controls_used(), problem.entry,
            problem.entry_time, problem.workspace,
        )  # fmt: skip
        output["verified"] = bool(check.ok)  # re-simulated with the accurate solver: bounds, obstacles, target
        if not check.ok:
            print(f"needlejax: warning: the plan re-simulated accurately misses: {check}", file=sys.stderr)
    if args.out:
        _headless()
        from .plotting import save_plan

        save_plan(result, problem, config, args.out)
        (Path(args.out) / "plan.json").write_text(json.dumps(output, indent=2))
    return output


if __name__ == "__main__":
    sys.exit(main())
