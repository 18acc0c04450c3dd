"""The `needlejax` command (the README's "The command line"): parse arguments, call
`needlejax.runs`, print.

Nothing heavy is imported before the arguments are parsed: `--help` and `--version` answer
without loading JAX. The command, not the library, turns on float64, the Agg backend and
JAX's persistent compilation cache with needlejax's executables beside it
(`NEEDLEJAX_COMPILATION_CACHE=0` turns both off, `NEEDLEJAX_EXECUTABLE_CACHE=0` the second,
`NEEDLEJAX_CACHE_DIR` moves them), with `EQX_ON_ERROR=nan` unless set (a cached executable
may hold no host callback).
"""

import argparse
import gc
import importlib.metadata
import json
import os
import sys
import warnings
from pathlib import Path

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


def _version() -> str:
    try:
        return importlib.metadata.version("needlejax")
    except importlib.metadata.PackageNotFoundError:  # a source tree
        return "0.0.0"


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("scenario", help="scenario file (TOML)")
    common.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a scalar by dotted path"
    )
    common.add_argument("--json", action="store_true", help="print exactly one JSON object on standard output")
    parser = argparse.ArgumentParser(prog="needlejax", description="Bevel-tip needle insertion in moving tissue.")
    parser.add_argument("--version", action="version", version=f"needlejax {_version()}")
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
        "--sweep", action="append", default=[], metavar="KEY=START:STOP:N", help="plan every point of a grid"
    )
    plan.add_argument(
        "--out",
        metavar="DIR",
        help="write the tree, real-space snapshots, an animation and plan.json there (sweep: plan_sweep.npz)",
    )
    for command in (simulate, plan):
        command.add_argument(
            "--devices",
            type=int,
            metavar="N",
            help="shard a sweep over N devices (on CPU: N host devices; default: all there are)",
        )
        command.add_argument(
            "--processes", type=int, metavar="P", help="run a sweep in P processes (jax.distributed), one per host"
        )
        command.add_argument("--process-id", type=int, metavar="I", help="this process's index, 0 to P-1")
        command.add_argument(
            "--coordinator", metavar="HOST:PORT", help="where process 0 listens for the others (jax.distributed)"
        )
    optimize = commands.add_parser(
        "optimize", parents=[common], help="choose the entry (angle, point, time) and durations by gradients"
    )
    optimize.add_argument(
        "--out",
        metavar="DIR",
        help="write the objective history, the landscape, the plan's figures and optimize.json there",
    )
    robust = commands.add_parser(
        "robust", parents=[common], help="P(success) of [insertion] under [uncertainty], from sampled needles"
    )
    robust.add_argument(
        "--out",
        metavar="DIR",
        help="write the fan of sampled needles, the final-distance histogram and robust.json there",
    )
    robust.add_argument(
        "--devices", type=int, metavar="N", help="shard the samples over N devices (on CPU: N host devices)"
    )
    figures = commands.add_parser(
        "figures", help="write every figure that applies to a scenario, or (--thesis) the thesis's whole set"
    )
    figures.add_argument("scenario", nargs="?", help="scenario file (TOML); omit with --thesis")
    figures.add_argument("--thesis", action="store_true", help="regenerate every thesis figure from scenarios/")
    figures.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a scalar by dotted path"
    )
    figures.add_argument("--out", metavar="DIR", required=True, help="where to write the figures")
    figures.add_argument("--scenarios", metavar="DIR", default="scenarios", help="the shipped scenarios (--thesis)")
    return parser


def _switched_off(variable: str) -> bool:
    """Whether an environment variable says `0`, `off`, `false` or `no`."""
    return os.environ.get(variable, "1").lower() in ("0", "off", "false", "no")


def compilation_cache_directory() -> Path | None:
    """Where the command keeps JAX's persistent compilation cache, or `None` when
    `NEEDLEJAX_COMPILATION_CACHE` is `0`/`off`/`false`/`no`.

    Returns:
        `$NEEDLEJAX_CACHE_DIR`, else `$XDG_CACHE_HOME/needlejax/jax` (`~/.cache/needlejax/jax`).
    """
    if _switched_off("NEEDLEJAX_COMPILATION_CACHE"):
        return None
    from .runs import default_cache_directory  # the standard library only: no JAX yet

    return default_cache_directory()


def distributed_error(args) -> str | None:
    """What is wrong with a command's `--processes`, `--process-id`, `--coordinator` and
    `--devices`, before JAX starts.

    Args:
        args: the parsed command line.

    Returns:
        The message, or `None` when nothing is wrong.
    """
    given = [getattr(args, name, None) is not None for name in ("processes", "process_id", "coordinator")]
    devices = getattr(args, "devices", None)
    if devices is not None and devices < 1:
        return f"--devices {devices}: expected a positive number of devices"
    if not any(given):
        return None
    if not all(given):
        return "--processes, --process-id and --coordinator go together"
    if not args.sweep:
        return "--processes runs a sweep in several processes: give --sweep too"
    if args.processes < 1 or not 0 <= args.process_id < args.processes:
        return f"--processes {args.processes} --process-id {args.process_id}: expected 0 <= I < P"
    host, _, port = args.coordinator.rpartition(":")
    if not host or not port.isdigit():
        return f"--coordinator {args.coordinator}: expected HOST:PORT"
    if devices is not None and devices % args.processes:
        return f"--devices {devices}: a whole number of devices in each of the {args.processes} processes"
    return None


def _configure_jax(args=None) -> None:
    # Equinox's runtime checks are host callbacks, and JAX never caches an executable that
    # holds one; the rollouts report their failures as statuses (throw=False) instead.
    os.environ.setdefault("EQX_ON_ERROR", "nan")
    devices, processes = getattr(args, "devices", None), getattr(args, "processes", None)
    local = devices // processes if devices and processes else devices
    flags = os.environ.get("XLA_FLAGS", "")
    if local and local > 1 and "xla_force_host_platform_device_count" not in flags:
        # On CPU, N devices are N host devices, which XLA makes only when asked before JAX
        # starts; an accelerator's devices are its own (and --devices may not exceed them).
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={local}".strip()
    import jax

    jax.config.update("jax_enable_x64", True)
    directory = compilation_cache_directory()
    if directory is not None:
        from .runs import use_compilation_cache

        use_compilation_cache(directory)  # healed first: what a killed run may have left half-written
    from .runs import use_executable_cache

    # Beside JAX's cache, which still traces each function in each process: ours skips that.
    ours = directory is not None and not _switched_off("NEEDLEJAX_EXECUTABLE_CACHE")
    use_executable_cache(directory / "executables" if ours else None)
    if processes is not None:
        # CPU devices of several processes talk through gloo; accelerators use their own.
        try:
            jax.config.update("jax_cpu_collectives_implementation", "gloo")
        except AttributeError:  # a JAX without the option chooses its CPU collectives itself
            pass
        jax.distributed.initialize(
            coordinator_address=args.coordinator, num_processes=processes, process_id=args.process_id,
            initialization_timeout=int(os.environ.get("NEEDLEJAX_INITIALIZATION_TIMEOUT", "300")),
        )  # fmt: skip


class _Progress:
    """Phases (and the planner's samples) on standard error, with rich, on a terminal only."""

    def __init__(self, enabled: bool):
        self.enabled, self.task, self.progress = enabled, None, None

    def __enter__(self):
        if self.enabled:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn

            self.progress = Progress(
                SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                console=Console(stderr=True), transient=True,
            )  # fmt: skip
            self.progress.__enter__()
            self.task = self.progress.add_task("starting", total=None)
        return self

    def __exit__(self, *exc):
        if self.progress is not None:
            self.progress.__exit__(*exc)

    def phase(self, name: str, total: int | None = None) -> None:
        if self.progress is not None:
            self.progress.update(self.task, description=name, total=total, completed=0)

    def count(self, name: str):
        """An `on_progress(done, total)` callback that shows `name` with a bar."""

        def update(done, total):
            self.progress.update(self.task, description=name, total=total, completed=done)

        return update

    def samples(self, drawn, nodes) -> None:
        if self.progress is not None:
            self.progress.update(self.task, completed=int(drawn), description=f"planning, {int(nodes)} nodes")


def main(argv: list[str] | None = None) -> int:
    """Run the `needlejax` command.

    Args:
        argv: the arguments (default: `sys.argv[1:]`).

    Returns:
        The exit status: 0 done, 2 bad input or a singular map, 1 the solver failed, 130
        interrupted (Ctrl-C: one line, no traceback; temporary files are removed on the way
        out and `--out` is written whole or not at all).
    """
    from .runs import interrupted

    try:
        status = _main(argv)
        if not interrupted():
            _close_cache()
            return status
    except KeyboardInterrupt:  # the journal stays: work abandoned in XLA may still write
        pass
    # Also when the interrupt's exception was lost on the way (`runs._interrupts.catch_interrupts`).
    print("needlejax: interrupted", file=sys.stderr)
    return EXIT_INTERRUPTED


def _close_cache() -> None:
    """End this run's journal in JAX's cache (`runs.open_cache`), if the command opened one."""
    directory = compilation_cache_directory()
    if directory is not None:  # (a run that never opened it has no journal to end)
        from .runs import close_cache

        close_cache(directory)


def command() -> None:
    """The `needlejax` executable: `main`, then exit with its status. After Ctrl-C the process
    ends at once (`os._exit`): a compilation or computation it abandoned may still run in
    XLA's threads, and the interpreter's teardown would wait for it, or crash under it."""
    from .runs import catch_interrupts

    catch_interrupts()
    status = main()
    if status == EXIT_INTERRUPTED:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    # The interpreter's last collection walks the million objects JAX and the traces leave:
    # 0.3 s of a warm 3 s command. Frozen, they are not walked (the process ends anyway).
    gc.freeze()
    sys.exit(status)


def _main(argv):
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command == "figures" and args.thesis == (args.scenario is not None):
        parser.error("figures: give a SCENARIO or --thesis, not both")
    if args.command == "figures":
        return _figures(args)
    problem = distributed_error(args)
    if problem:
        print(f"needlejax: {problem}", file=sys.stderr)
        if args.json:
            print(json.dumps({"status": "error", "error": problem}))
        return EXIT_BAD_INPUT
    stdout = None
    if getattr(args, "processes", None) is not None:
        # gloo, the CPU collectives, prints to file descriptor 1: standard output holds only
        # the result, so until then descriptor 1 is standard error.
        sys.stdout.flush()
        stdout = os.dup(1)
        os.dup2(2, 1)
    with _Progress(sys.stderr.isatty()) as progress:
        progress.phase("importing JAX")
        _configure_jax(args)
        import jax

        from . import InputError
        from .runs import RunError
        from .scenario import IgnoredKeyWarning, ScenarioError, load
        from .uncertainty import NoiselessWarning

        ours = (IgnoredKeyWarning, NoiselessWarning)  # one line each on standard error

        lead = jax.process_index() == 0  # with several processes, process 0 reports and writes
        unwritten = None
        try:
            check_out(args.out)
            scenario = load(args.scenario, args.set)
            for line in unused_settings(args.command, args.set):
                print(f"needlejax: warning: {line}", file=sys.stderr)
            with warnings.catch_warnings(record=True) as ignored:
                for category in ours:
                    warnings.simplefilter("always", category)
                run = _run(scenario, args, progress)
            for warning in ignored:  # one line each; any other warning goes on as Python shows it
                if issubclass(warning.category, ours):
                    print(f"needlejax: warning: {warning.message}", file=sys.stderr)
                else:
                    warnings.showwarning(warning.message, warning.category, warning.filename, warning.lineno)
            if args.out and lead:
                progress.phase("writing figures")
                _headless()
                try:
                    save_whole(run.save, args.out)
                except OSError as failed:  # the result stands; it is printed, then this line
                    unwritten = RunError(f"--out {args.out}: cannot write there ({failed.strerror or failed})")
            error = None
        except (ScenarioError, RunError, InputError) as caught:
            error = caught
        finally:
            if stdout is not None:
                sys.stdout.flush()
                os.dup2(stdout, 1)
        if error is not None:
            print(f"needlejax: {error}", file=sys.stderr)
            if args.json:
                print(json.dumps({"status": getattr(error, "status", "error"), "error": str(error)}))
            return EXIT_BAD_INPUT
    if lead:
        _report(run, args)
    if unwritten is not None:
        print(f"needlejax: {unwritten}", file=sys.stderr)
        return EXIT_BAD_INPUT
    status = run.result["status"]
    if status in ("singular_map", "nonfinite"):  # a sweep row's (a single rollout's raised above)
        return EXIT_BAD_INPUT
    return EXIT_FAILURE if status in ("max_steps", "solver_failed") else EXIT_OK


USED_SECTIONS = {
    "simulate": ("needle", "tissue", "entry", "insertion", "solver", "workspace", "target"),
    "plan": ("needle", "tissue", "entry", "workspace", "target", "planner", "uncertainty"),
    "optimize": ("needle", "tissue", "entry", "insertion", "workspace", "target", "planner", "optimize", "uncertainty"),
    "robust": ("needle", "tissue", "entry", "insertion", "workspace", "target", "planner", "uncertainty"),
}  # fmt: skip
"""The scenario sections each command reads: a `--set` elsewhere changes nothing."""


def unused_settings(command: str, settings: list[str] | None) -> list[str]:
    """One line for each `--set KEY=VALUE` in a section `command` does not read.

    Args:
        command: `simulate`, `plan`, `optimize` or `robust`.
        settings: the `--set` strings.

    Returns:
        The warnings' lines (none when every key is read).
    """
    used = USED_SECTIONS.get(command)
    lines = []
    for setting in settings or []:
        key = setting.partition("=")[0].strip()
        section = key.partition(".")[0]
        if used is not None and section not in used:
            lines.append(f"--set {key}: `{command}` does not read [{section}], so it changes nothing")
    return lines


def check_out(out: str | None) -> None:
    """Refuse an `--out` that cannot be written, before any work is done.

    Args:
        out: the `--out` folder, or `None`.

    Raises:
        RunError: naming `--out` and why.
    """
    from .runs import RunError

    if out is None:
        return
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise RunError(f"--out {out}: exists and is not a folder")
    existing = next(p for p in [path, *path.absolute().parents] if p.exists())
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        raise RunError(f"--out {out}: cannot write in {existing}")


def save_whole(save, out: str) -> None:
    """Write `--out` whole or not at all: `save` writes into a temporary folder beside it,
    whose files are then renamed into place.

    Args:
        save: `save(folder)` writes the files.
        out: the `--out` folder.
    """
    import shutil
    import tempfile

    target = Path(out)
    created = not target.exists()
    target.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=target, prefix=".needlejax-"))
    from .runs import interrupted

    try:
        save(staging)
        if interrupted():  # a Ctrl-C whose exception was lost on the way: nothing goes in
            raise KeyboardInterrupt
        for path in staging.iterdir():
            os.replace(path, target / path.name)
    except BaseException:  # Ctrl-C or a failed save: a folder made for it goes too
        if created:
            shutil.rmtree(target, ignore_errors=True)
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _figures(args) -> int:
    """`needlejax figures`: write the figures, print one path a line."""
    with _Progress(sys.stderr.isatty()) as progress:
        progress.phase("importing JAX")
        _configure_jax()
        _headless()
        from . import InputError, runs
        from .runs import RunError
        from .scenario import ScenarioError, load

        progress.phase("computing and drawing")
        written = []
        try:
            check_out(args.out)
            if args.thesis:
                if not Path(args.scenarios).is_dir():
                    raise RunError(f"--scenarios {args.scenarios}: no such folder (run from the repository's root)")
                save_whole(lambda folder: written.extend(runs.thesis_figures(folder, args.scenarios)), args.out)
            else:
                scenario = load(args.scenario, args.set)
                save_whole(lambda folder: written.extend(runs.scenario_figures(scenario, folder)), args.out)
        except (ScenarioError, RunError, InputError) as error:
            print(f"needlejax: {error}", file=sys.stderr)
            return EXIT_BAD_INPUT
    for path in written:
        print(Path(args.out) / path.name)
    return EXIT_OK


def _run(scenario, args, progress):
    from . import runs

    devices = getattr(args, "devices", None)
    if args.command == "robust":
        progress.phase("compiling")
        return runs.robust_scenario(
            scenario, devices=devices, on_progress=progress.count("sampling needles") if progress.enabled else None
        )
    if devices is not None and not args.sweep:
        raise runs.RunError("--devices shards a sweep: give --sweep too")
    if args.command == "plan" and args.sweep:
        progress.phase("compiling and planning the sweep")
        return runs.plan_sweep_scenario(scenario, args.sweep, devices=args.devices)
    if args.command == "plan":
        return runs.plan_scenario(
            scenario,
            on_step=progress.samples if progress.enabled else None,
            on_phase=lambda name: progress.phase(
                {
                    "compile": "compiling the planner",
                    "plan": "planning",
                    "verify": "verifying the plan",
                    "robust": "judging the earliest goal nodes' plans under [uncertainty]",
                }[name],
                total=scenario.planner_config().iterations if name == "plan" else None,
            ),
        )
    if args.command == "optimize":
        from .runs import optimize_scenario

        names = {
            "compile": "compiling", "plan": "planning from every candidate entry", "optimize": "optimizing every start",
            "verify": "verifying", "refine": "refining the entry and durations",
            "robust": "raising P(success) under [uncertainty]",
        }  # fmt: skip
        return optimize_scenario(scenario, on_phase=lambda name: progress.phase(names[name]))
    if args.sweep:
        if args.grad:
            raise runs.RunError("--grad and --sweep cannot be combined")
        progress.phase("compiling and running the sweep")
        return runs.sweep_scenario(scenario, args.sweep, devices=args.devices)
    progress.phase("compiling and simulating")
    return runs.simulate_scenario(scenario, grad=args.grad)


def _report(run, args) -> None:
    from .runs import SWEEP_ROWS_PRINTED, PlanRun

    result = run.result
    if isinstance(run, PlanRun) and result.get("verified") is False:
        print(f"needlejax: warning: the plan re-simulated accurately misses: {run.check}", file=sys.stderr)
    if result.get("reason"):
        print(f"needlejax: {result['reason']}", file=sys.stderr)
    if result["status"] == "max_steps":
        print(
            "needlejax: the adaptive solver ran out of steps on a segment: raise solver.max_steps, "
            'or use solver.method = "fixed"',
            file=sys.stderr,
        )
    elif result["status"] == "singular_map":
        print("needlejax: a sweep row met a singular map (det J <= 0): see statuses", file=sys.stderr)
    if result.get("n", 0) > SWEEP_ROWS_PRINTED and not args.out:
        print(
            f"needlejax: {result['n']} rows are more than {SWEEP_ROWS_PRINTED}: give --out DIR to get them in DIR/sweep.npz",
            file=sys.stderr,
        )
    if args.json:
        print(json.dumps(result))
        return
    for key, value in result.items():
        print(f"{key}: {json.dumps(value)}")


def _headless() -> None:
    """Files only, no windows: the command line, not the library, chooses the backend."""
    import matplotlib

    matplotlib.use("Agg")


if __name__ == "__main__":
    command()
