"""``lcer train``, ``enjoy``, ``suite`` and ``report``: the command line over the library.

Every bad input ends in one line ``lcer <command>: error: ...`` and exit code 2; an
interrupted run (Ctrl-C, SIGTERM) says how to resume it and exits with 130.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, NoReturn

from lcer.config import add_config_arguments, overrides_from_args, resolve_config
from lcer.reporting.archive import CARRY_LIMIT_MIB
from lcer.rundir import SAFETY_CHECKPOINT_MINUTES

EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 1, 2, 130


class OneLineParser(argparse.ArgumentParser):
    """argparse, but an error is a single line (the usage block is for ``--help``)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _train_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "train",
        help="train one agent on one env (thesis presets)",
        description="Train SAC with an lcer buffer (or a SAC baseline) with the thesis' "
        "hyperparameters. Flags override the preset and --config.",
    )
    parser.add_argument("--env", help="gymnasium id, e.g. Hopper-v5")
    parser.add_argument("--agent", help="sac, sac-utd<N>, sac-nub<N>, lcer-rm, lcer-cc, nmer")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue an interrupted run")
    parser.add_argument("--out", default="runs", help="parent folder of the run (default: runs)")
    parser.add_argument("--name", help="run folder name (default: ENV_AGENT_sSEED)")
    parser.add_argument("--config", metavar="FILE.toml", help="flat TOML of settings")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--cores",
        type=_core_list,
        help="run on these cores only, with as many BLAS / OpenMP / JAX / torch threads, "
        "comma-separated (e.g. 1: one run per core, beside other runs; not a run setting)",
    )
    parser.add_argument(
        "--checkpoint-minutes",
        type=float,
        default=SAFETY_CHECKPOINT_MINUTES,
        metavar="M",
        help="also checkpoint the current step after M minutes of wall time since the last "
        "checkpoint, so that a kill without warning loses at most M minutes "
        f"(0: scheduled checkpoints only; default {SAFETY_CHECKPOINT_MINUTES:g})",
    )
    add_config_arguments(parser, skip=("env", "agent"))


def _enjoy_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("enjoy", help="play a trained policy, optionally record a video")
    parser.add_argument("run_dir", metavar="RUN_DIR")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0, help="reset seed of the first episode")
    parser.add_argument("--video", metavar="OUT.mp4|OUT.gif", help="record headless (EGL)")
    parser.add_argument("--stochastic", action="store_true", help="sample actions")


def _suite_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("suite", help="run a thesis table's envs x agents x seeds")
    actions = parser.add_subparsers(dest="suite_command", required=True, parser_class=OneLineParser)
    actions.add_parser("list", help="the built-in suites")
    run = actions.add_parser(
        "run",
        help="run (or resume) every run of a suite",
        description="Every (env, agent, seed) becomes an lcer train run directory under --out. "
        "Rerunning the command skips finished runs and resumes interrupted ones.",
    )
    status = actions.add_parser(
        "status",
        help="where each run of a suite stands, and the time still to come",
        description="Reads the run directories only (safe beside a running suite): each "
        "run finished, running, stopped (with the checkpoint a resume starts from), failed or "
        "pending, and the hours of one core the rest needs at the rates measured so far.",
    )
    restore = actions.add_parser(
        "restore",
        help="put a report's archived runs back into a results folder",
        description="`lcer report` keeps each finished run's config, progress rows and state "
        "in REPORT/runs/ (and, with --carry-checkpoints, each unfinished run's newest "
        "checkpoint). This copies them into --out (a new machine's results folder), so "
        "`lcer suite run` reuses the finished runs instead of training them again and "
        "resumes the carried ones. Runs --out already holds are left as they are, unless a "
        "carried checkpoint is further along than an unfinished one.",
    )
    restore.add_argument("report", metavar="REPORT", help="a report folder (or its runs/)")
    restore.add_argument("--out", required=True, help="the results folder to fill")
    for command in (run, status):
        command.add_argument(
            "suite",
            metavar="NAME|FILE|FOLDER",
            help="built-in suite name, a suite .toml, or a results folder a suite has run "
            "into (its suite and scale are read from its suite.json)",
        )
        command.add_argument("--scale", help="quick (default), first or thesis")
        command.add_argument("--out", help="results folder (default: results/NAME-SCALE)")
        command.add_argument(
            "--envs",
            type=_name_list,
            help="only these of the suite's env ids, comma-separated, run in this order "
            "(e.g. Walker2d-v5,AntTruncated-v5)",
        )
        command.add_argument(
            "--agents",
            type=_name_list,
            help="only these of the suite's agents, comma-separated (e.g. sac-utd20,lcer-rm)",
        )
        command.add_argument(
            "--seeds",
            type=_seed_list,
            help="only these seeds, in this order, e.g. 2,1; a seed the suite does not list "
            "adds its runs (e.g. 3,4 for two more seeds of every cell asked), which later runs "
            "and statuses of the folder include",
        )
    run.add_argument("--workers", type=int, help="local processes (default: one per core)")
    run.add_argument(
        "--cores",
        type=_core_list,
        help="local: run the workers on these cores only, comma-separated (e.g. 1: one suite "
        "per core, each into its own --out)",
    )
    run.add_argument("--backend", choices=("local", "ray"), default="local")
    run.add_argument("--address", help="Ray cluster address (default: RAY_ADDRESS or auto)")
    run.add_argument("--cpus-per-run", type=int, default=1, help="Ray: CPUs each run declares")
    run.add_argument("--gpus-per-run", type=float, default=0, help="Ray: GPUs each run declares")


def _name_list(text: str) -> list[str]:
    names = [name.strip() for name in text.split(",") if name.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected comma-separated names, e.g. sac-utd20,lcer-rm")
    return names


def _int_list(text: str, expected: str, least: int | None = None) -> list[int]:
    """Comma-separated integers (each at least ``least``), or an argparse error saying
    what was ``expected``."""
    try:
        numbers = [int(number) for number in _name_list(text)]
    except ValueError:
        numbers = None
    if numbers is None or (least is not None and min(numbers) < least):
        raise argparse.ArgumentTypeError(f"expected {expected}; got {text!r}")
    return numbers


def _seed_list(text: str) -> list[int]:
    return _int_list(text, "comma-separated integers from 0, e.g. 1,2", least=0)


def _core_list(text: str) -> list[int]:
    return _int_list(text, "comma-separated core numbers from 0, e.g. 0 or 0,1", least=0)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a number above 0, got {text!r}")
    return value


def _report_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("report", help="tables and figures from run directories")
    parser.add_argument("dir", metavar="DIR", help="folder of run directories (a suite's --out)")
    parser.add_argument("--out", help="report folder (default: DIR/report)")
    parser.add_argument(
        "--carry-checkpoints",
        action="store_true",
        help="also keep each unfinished run's newest checkpoint, gzip-compressed, in "
        "REPORT/runs/ (about 25 MiB for an AntTruncated run), so that after `lcer suite "
        "restore` on a new machine `lcer suite run` resumes it bit for bit",
    )
    parser.add_argument(
        "--carry-limit-mib",
        type=_positive_float,
        default=CARRY_LIMIT_MIB,
        metavar="MIB",
        help="refuse a carry that adds and replaces more than this many MiB of committed "
        "checkpoints (a landing counts what is added and what is removed; default "
        f"{CARRY_LIMIT_MIB:.0f})",
    )


def build_parser() -> OneLineParser:
    parser = OneLineParser(prog="lcer", description="Local Cluster Experience Replay")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    _train_parser(sub)
    _enjoy_parser(sub)
    _suite_parser(sub)
    _report_parser(sub)
    for command in sub.choices.values():  # each command's own usage errors
        command.set_defaults(command_parser=command)
    return parser


def _train(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """Set-up errors (flags, config file, env id, run dir) are usage errors; the run is not."""
    if args.cores is not None:  # before JAX and torch start their thread pools
        from lcer.experiments.runner import pin_to_cores, usable_cores

        try:
            pin_to_cores(usable_cores(args.cores))
        except ValueError as exc:
            parser.error(f"--{exc}")
    overrides = overrides_from_args(args, skip=("env", "agent"))
    if not args.checkpoint_minutes >= 0:  # also NaN
        parser.error(f"--checkpoint-minutes must be >= 0, got {args.checkpoint_minutes!r}")
    if args.resume:
        if args.env or args.agent or args.config or overrides:
            parser.error("--resume continues a run with its stored config; give no settings")
    elif not args.env or not args.agent:
        parser.error("--env and --agent are required (or --resume RUN_DIR)")
    else:
        try:  # the settings' errors, before lcer.training loads the learner libraries (3 s)
            config = resolve_config(args.env, args.agent, overrides, args.config)
        except ValueError as exc:
            parser.error(str(exc))
    from lcer.training import create_run, open_run, run_training

    try:
        if args.resume:
            config, run = open_run(args.resume)
        else:
            run = create_run(config, out=args.out, name=args.name)
        run.acquire()
    except ValueError as exc:
        parser.error(str(exc))
    print(f"run directory: {run.path}", flush=True)
    from lcer.buffers.finite import NonFiniteTransitionError
    from lcer.rundir import CheckpointWriteError
    from lcer.training import DamagedRunError, stop_message

    try:
        result = run_training(
            config,
            run,
            progress=not args.no_progress,
            resume=bool(args.resume),
            checkpoint_minutes=args.checkpoint_minutes,
        )
    except NonFiniteTransitionError as exc:
        print(
            f"lcer train: error: {exc}. The run stopped; its checkpoints are intact "
            f"(`lcer train --resume {run.path}` continues it)",
            file=sys.stderr,
        )
        return EXIT_FAILED
    except (DamagedRunError, CheckpointWriteError) as exc:
        print(f"lcer train: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt as exc:
        print(
            f"\nlcer train: {stop_message(exc)}; continue with `lcer train --resume {run.path}`",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    if result.already_finished:
        print(f"{result.run_dir}: the run already finished; nothing to do")
        return 0
    if result.resumed_from is not None:
        print(f"resumed from the checkpoint at step {result.resumed_from}")
    last = result.rows[-1]
    print(
        f"{result.run_dir}: {int(last['timesteps'])} steps in {last['wall_time_s']:.1f} s; "
        f"eval mean {last['eval_mean']:.1f} (IQR {last['eval_iqr']:.1f}), "
        f"{int(last['gradient_steps'])} gradient steps"
    )
    return 0


def _enjoy(args: argparse.Namespace) -> int:
    from lcer.enjoy import enjoy

    returns = enjoy(
        args.run_dir,
        episodes=args.episodes,
        video=args.video,
        seed=args.seed,
        deterministic=not args.stochastic,
    )
    for i, value in enumerate(returns):
        print(f"episode {i}: return {value:.1f}")
    print(f"mean return {sum(returns) / len(returns):.1f} over {len(returns)} episodes")
    if args.video:
        print(f"video written to {args.video}")
    return 0


def _suite(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import time

    from lcer.experiments.suite import builtin_suites, run_suite

    start = time.perf_counter()
    if args.suite_command == "list":
        print("\n".join(builtin_suites()))
        return 0
    if args.suite_command == "restore":
        from lcer.reporting.archive import restore_runs
        from lcer.rundir import RunDirectory

        restored, kept = restore_runs(args.report, args.out)
        resumable = [run for run in restored if RunDirectory(run).checkpoints()]
        print(
            f"{len(restored) - len(resumable)} finished runs restored into {args.out}"
            + (
                f"; {len(resumable)} unfinished, which resume from their carried checkpoints"
                if resumable
                else ""
            )
            + (f"; {len(kept)} it already held were left as they are" if kept else "")
        )
        return 0
    if args.suite_command == "status":
        from lcer.experiments.status import format_status
        from lcer.experiments.suite import suite_status

        suite, cells = _suite_cells(args)
        statuses = suite_status(suite, **cells)
        print(format_status(statuses))
        return 0
    suite, cells = _suite_cells(args)
    try:
        outcomes = run_suite(
            suite,
            **cells,
            workers=args.workers,
            cores=args.cores,
            backend=args.backend,
            address=args.address,
            cpus_per_run=args.cpus_per_run,
            gpus_per_run=args.gpus_per_run,
            log=lambda line: print(line, flush=True),
        )
    except KeyboardInterrupt:
        print("\nlcer suite: interrupted; rerun the same command to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    failed = [o for o in outcomes if not o.ok]
    for outcome in failed:
        print(f"FAILED {outcome.job.name}: {outcome.error}", file=sys.stderr)
    elapsed = time.perf_counter() - start
    print(f"{len(outcomes) - len(failed)} of {len(outcomes)} runs finished ({elapsed:.0f} s)")
    return 1 if failed else 0


def _suite_cells(args: argparse.Namespace) -> tuple[str, dict[str, Any]]:
    """The suite (name or file), and the scale, results folder and chosen cells that ``suite
    run`` and ``status`` share. A results folder given as the suite stands for the suite,
    scale and --out it recorded."""
    from lcer.experiments.suite import SUITE_FILE, builtin_suites, recorded_suite

    suite, scale, out = args.suite, args.scale, args.out
    folder = Path(suite)
    # a folder named like a built-in suite is that suite unless a suite has run into it
    if folder.is_dir() and ((folder / SUITE_FILE).is_file() or suite not in builtin_suites()):
        suite, recorded_scale = recorded_suite(folder)
        if out is not None and Path(out).resolve() != folder.resolve():
            raise ValueError(
                f"--out {out!r} and the results folder {str(folder)!r} differ; give one of them"
            )
        if scale is not None and scale != recorded_scale:
            raise ValueError(
                f"--scale {scale!r}: {str(folder)!r} holds the {recorded_scale!r} scale of "
                f"suite {suite!r}; leave --scale out"
            )
        scale, out = recorded_scale, str(folder)
    return suite, {
        "scale": scale or "quick",
        "out": out,
        "agents": args.agents,
        "seeds": args.seeds,
        "envs": args.envs,
    }


def _report(args: argparse.Namespace) -> int:
    from lcer.reporting.archive import ARCHIVE_FOLDER, carried_checkpoints, carry_cost
    from lcer.reporting.report import write_report

    limit = int(args.carry_limit_mib * 2**20)
    out = Path(args.out) if args.out else Path(args.dir) / "report"
    cost = None
    if args.carry_checkpoints:  # checked here once, so that write_report need not again
        cost = carry_cost(args.dir, out / ARCHIVE_FOLDER)
        cost.check(limit)
    path = write_report(args.dir, out, args.carry_checkpoints)
    print(f"report written to {path}")
    if cost is not None:
        archive = path.parent / ARCHIVE_FOLDER
        print(
            f"this carry adds {cost.added / 2**20:.0f} MiB and replaces "
            f"{cost.replaced / 2**20:.0f} MiB of committed checkpoints"
        )
        carried = carried_checkpoints(path.parent)
        size = sum(f.stat().st_size for c in carried for f in c.iterdir()) / 2**20
        print(f"{len(carried)} unfinished runs carry a checkpoint in {archive} ({size:.0f} MiB)")
        for checkpoint in carried:
            print(f"  {checkpoint.parent.parent.relative_to(archive)}: {checkpoint.name}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    sub: OneLineParser = args.command_parser
    if args.command == "train":
        return _train(args, sub)
    try:
        if args.command == "suite":
            return _suite(args, sub)
        if args.command == "report":
            return _report(args)
        return _enjoy(args)
    except ValueError as exc:
        sub.error(str(exc))


if __name__ == "__main__":
    sys.exit(main())
