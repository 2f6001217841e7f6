"""The ``ctxreward`` command.

    ctxreward study <name> [--runs R] [--iterations I] [--seed S] [--scene FILE] [--demo FILE] [--out DIR]
                           [--rule PRESET[+OPTION=VALUE...]] [--no-rrd] [--no-figures] [--jobs N] [--quiet] [--resume OUT] [study options]
        tip, generalize [--viapoints "x,y,z;x,y,z;x,y,z"], midpoint [--point 1.5], and every study
        the registry finds (``studies.registry``)
    ctxreward compare [--study tip] [--scene FILE] [--suite] [--methods paper,tip,cma,...] [--runs R] [--iterations I] [--seed S]
    ctxreward probe [--study tip] [--scene FILE] [--rollouts 5000] [--restarts 3] [--seed S] [--against both|initial|demo] [--objective claims|return]
    ctxreward demo --points FILE --out FILE [--duration 8] [--rate 50] [--overwrite]   (or --shipped)
    ctxreward sweep --study tip --seeds 0,1,2 [--scene A.toml --scene B.toml] [--runs 10,30] [--iterations 100,300]
                    [--jobs N | --scheduler ADDRESS] [--out DIR] [--rrd] [--no-figures]

Bad input (an :class:`~kinematics.errors.InputError`: scene, demonstration, via-point string, URDF,
option values, a directory to resume) exits with status 2 and one line saying what is wrong; any
other error is a bug and shows its traceback (status 1).
"""

from __future__ import annotations

import argparse
import re
import signal
import sys
from collections import Counter
from pathlib import Path

from studies import registry
from studies.signals import forget, handling, interrupt, raise_received, terminate
from studies.runner.checkpoint import read_spec, resumable, spec_from_record
from studies.tools import make_demo
from studies.tools.compare import BASELINES, run_compare
from studies.errors import InputError, OptionError, ResumeError
from studies.builtin.generalize import parse_viapoints
from studies.runner.outdir import OutputDirectory
from studies.resources import current_directory_problem, limit_reached
from studies.tools.probe import AGAINST, OBJECTIVES, probe, write_probe
from studies.outputs.results import headline
from studies.pipeline.settings import ITERATIONS, REWARD_COMPONENTS, RUNS, SEED, Setting
from studies.pipeline.provenance import readable_sha256
from studies.pipeline.rule import OPTIONS, PRESETS, parse_rule
from studies.runner.run import StudyInterrupted, run_study
from studies.pipeline.scene import DEFAULT_SCENE, Scene, suite_scenes
from studies.outputs.schema import GeneralizeSummary, Summary
from studies.pipeline.setup import StudySpec
from studies.tools.sweep import grid, run_sweep

__all__ = ["main", "build_parser", "parse_viapoints"]


MAX_LIST = 10_000  # values in a sweep's list: each is at least one study


def parse_int_list(text: str, what: str, setting: Setting) -> list[int]:
    """``"0,1,2"`` or ``"0-4"`` → a list of at most MAX_LIST distinct values of ``setting``."""
    bounds = f"in {setting.bounds}"
    values: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part.strip()[1:]:
                first, last = (int(v) for v in part.split("-", 1))
                if last < first:
                    raise argparse.ArgumentTypeError(f"{what}: the range {part.strip()!r} is empty; write it low-high, e.g. {last}-{first}")
                if last - first >= MAX_LIST:
                    raise argparse.ArgumentTypeError(f"{what} holds at most {MAX_LIST} values, got {text!r}")
                values += list(range(first, last + 1))
            else:
                values.append(int(part))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be integers {bounds} like 0,1,2 or 0-4, got {text!r}") from None
    if not values or not all(setting.accepts(value) for value in values) or len(values) > MAX_LIST:
        raise argparse.ArgumentTypeError(f"{what} must be integers {bounds}, at most {MAX_LIST} of them, got {text!r}")
    twice = _repeated(values)
    if twice is not None:  # the same study twice in a sweep: one cell
        raise argparse.ArgumentTypeError(f"{what} lists {twice} more than once, got {text!r}; give each value once")
    return values


def _repeated(values: list):
    """The first value that ``values`` holds more than once, or None."""
    return next((value for value, count in Counter(values).items() if count > 1), None)


_positive_int = Setting("count", 1, 1_000_000).argument  # --jobs, --rollouts, --restarts


_step = Setting("step", 1e-6, 10, integer=False, unit="rest lengths").argument  # CMA-ES's initial step (probe --step)


def _frame(text: str) -> str:
    if not text.strip():
        raise argparse.ArgumentTypeError("expected the name of a frame of the URDF, got an empty name")
    return text


def _directory(text: str) -> Path:
    """A directory path; an empty one (an unset variable in a script, say) is an error, not the current directory."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a directory, got an empty path (an unset variable?); "
                                         "give '.' to mean the current directory")
    return Path(text)


def _rule(text: str) -> str:
    """An update rule PRESET[+OPTION=VALUE...], checked now."""
    try:
        return parse_rule(text).label
    except InputError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _methods(text: str) -> list[str]:
    names = [name.strip() for name in text.split(",") if name.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated methods: update rules PRESET[+OPTION=VALUE...] or {list(BASELINES)}")
    try:
        methods = [name if name in BASELINES else parse_rule(name).label for name in names]
    except InputError as error:
        raise argparse.ArgumentTypeError(f"{error}; or a baseline of {list(BASELINES)}") from None
    twice = _repeated(methods)
    if twice is not None:
        raise argparse.ArgumentTypeError(f"method {twice!r} is listed more than once in {text!r}; give each method once")
    return methods


def _distinct_scenes(paths: list[Path]) -> list[Scene]:
    """The scenes of ``paths``, each read and checked (every section); refused if two are the same
    scene: the same file by two paths, or copies whose demonstrations are the same too (a study run twice)."""
    seen: dict[tuple[str, str], Path] = {}
    scenes = []
    for path in paths:
        scene = registry.load_scene(path)
        demo = scene.demonstration.file
        key = (scene.sha256, readable_sha256(demo) or str(demo))
        if key in seen:
            raise OptionError(f"--scene {path} is given more than once (as {seen[key]} too, the same scene and "
                              f"demonstration); give each scene once")
        seen[key] = path
        scenes.append(scene)
    return scenes


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, status 2, no usage dump
        sys.stderr.write(f"ctxreward: error: {message}\n")
        raise SystemExit(2)


def _add_common_study_arguments(sub: argparse.ArgumentParser, name: str) -> None:
    sub.add_argument("--runs", type=RUNS.argument, help=f"independent runs, up to {RUNS.high:.0f} (default: the scene's)")
    sub.add_argument("--iterations", type=ITERATIONS.argument, help=f"iterations per run, up to {ITERATIONS.high:.0f} (default: the scene's)")
    sub.add_argument("--seed", type=SEED.argument, help="seed of the runs' random streams (default: 0)")
    sub.add_argument("--scene", type=Path, help="scene TOML file (default: studies/scenes/paper.toml)")
    sub.add_argument("--demo", type=Path, help="WAM joint trajectory CSV (default: the scene's)")
    sub.add_argument("--reward-components", type=REWARD_COMPONENTS.argument,
                     help="K^r: a number, 'auto' (by BIC) or 'dirichlet' (default: the scene's)")
    sub.add_argument("--urdf", type=Path, help="the demonstrator's URDF (default: the shipped WAM 7-DOF)")
    sub.add_argument("--tool-frame", type=_frame, help="its end-effector frame (default: tool)")
    sub.add_argument("--out", type=_directory, help=f"output directory (default: results/{name})")
    sub.add_argument("--no-rrd", action="store_true", help="do not write trials.rrd")
    sub.add_argument("--no-figures", action="store_true",
                     help="do not draw the figures (*.png); report.md says so. Faster, for studies read through summary.json")
    sub.add_argument("--jobs", type=_positive_int, default=1, help="worker processes for the runs")
    sub.add_argument("--scheduler", type=_scheduler, help="address of a Dask scheduler whose workers refine the runs "
                     "(tcp://host:8786; docs/cli.md)")
    sub.add_argument("--quiet", action="store_true", help="no progress bar")
    sub.add_argument("--serial-outputs", action="store_true",
                     help="write the recording and figures here, after the refinement (default: in a helper process "
                          "forked at the start, whose start-up overlaps the refinement)")
    sub.add_argument("--rule", type=_rule, metavar="PRESET[+OPTION=VALUE...]",
                     help=f"the refinement's update rule: a preset of {list(PRESETS)} with options of {list(OPTIONS)} set on it, "
                          f"e.g. tip_locked+pass_guard=0 (default: the scene's, else 'tip', 'tip_locked' for tip-locked studies)")
    sub.add_argument("--resume", type=_directory, metavar="OUT",
                     help="continue the interrupted study in OUT, with the settings and outputs it started with (read from OUT)")
    sub.add_argument("--overwrite", action="store_true", help="replace what the output directory holds (default: refuse)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ctxreward", description="Skill transfer by context-dependent rewards.")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    study_parser = commands.add_parser("study", help="run one of the studies")
    kinds = study_parser.add_subparsers(dest="study", required=True, parser_class=_Parser)
    for name, study in registry.studies_by_name().items():
        sub = kinds.add_parser(name, help=study.help)
        _add_common_study_arguments(sub, name)
        study.add_arguments(sub)
    sweepable = [name for name, study in registry.studies_by_name().items() if study.sweepable]
    compare = commands.add_parser("compare", help="update rules, a context-free ablation and CMA-ES, on a scene or the suite")
    compare.add_argument("--study", choices=sweepable, default="tip", help="the study whose setup every method refines (default: tip)")
    compare.add_argument("--scene", type=Path, action="append", help="scene file (repeat for several; default: the paper's)")
    compare.add_argument("--suite", action="store_true", help="every scene of the suite (studies/scenes/suite_*.toml)")
    compare.add_argument("--methods", type=_methods, metavar="M1,M2,...",
                         help=f"comma-separated: update rules PRESET[+OPTION=VALUE...] and {list(BASELINES)} "
                              f"(default: {', '.join([*PRESETS, *BASELINES])})")
    compare.add_argument("--runs", type=RUNS.argument, help="runs per method (default: the scene's)")
    compare.add_argument("--iterations", type=ITERATIONS.argument, help="rollouts per run, the same budget for every method (default: the scene's)")
    compare.add_argument("--seed", type=SEED.argument, default=0, help="seed of the runs' random streams, the same for every method (default: 0)")
    compare.add_argument("--reward-components", type=REWARD_COMPONENTS.argument, help="K^r: a number, 'auto' or 'dirichlet' (default: the scene's)")
    compare.add_argument("--out", type=_directory, default=Path("results") / "compare", help="output directory (default: results/compare)")
    compare.add_argument("--quiet", action="store_true", help="no line per method")
    compare.add_argument("--scheduler", type=_scheduler, help="address of a Dask scheduler whose workers run the scene × method cells")
    probe = commands.add_parser("probe", help="can the claims be met at all? CMA-ES on the claims themselves (studies.tools.probe)")
    probe.add_argument("--study", choices=sweepable, default="tip", help="the study whose claims are probed (default: tip)")
    probe.add_argument("--scene", type=Path, help="scene file (default: the paper's)")
    probe.add_argument("--rollouts", type=_positive_int, default=5000, help="rollouts per restart (default 5000)")
    probe.add_argument("--restarts", type=_positive_int, default=3, help="independent CMA-ES runs (default 3)")
    probe.add_argument("--seed", type=SEED.argument, default=0, help="seed of the restarts (default: 0)")
    probe.add_argument("--step", type=_step, default=0.02,
                       help="CMA-ES's initial step, in rest lengths (q) and durations (t) (default 0.02)")
    probe.add_argument("--against", choices=AGAINST,
                       help="targets: the smaller of the demonstration's and the initial policy's passes (both), or one "
                            "(default: the study's claims: both for tip, initial for tip-locked)")
    probe.add_argument("--objective", choices=OBJECTIVES, default="claims",
                       help="what CMA-ES aims at: the claims (default), or the learned return (does its optimum meet the claims?)")
    probe.add_argument("--out", type=_directory, default=Path("results") / "probe", help="output directory (default: results/probe)")
    probe.add_argument("--scheduler", type=_scheduler, help="address of a Dask scheduler whose workers run the restarts")
    demo = commands.add_parser("demo", help="a WAM demonstration of your own from a tool path (studies.tools.make_demo)")
    make_demo.add_arguments(demo)
    sweep = commands.add_parser("sweep", help="run a grid of studies (seeds × scenes × settings)")
    sweep.add_argument("--study", choices=sweepable, default="tip", help="the study of every cell (default: tip)")
    sweep.add_argument("--seeds", type=lambda t: parse_int_list(t, "--seeds", SEED), default=[0], help="seeds, e.g. 0,1,2 or 0-9 (default: 0)")
    sweep.add_argument("--scene", type=Path, action="append", help="scene file (repeat for several; default: the paper's)")
    sweep.add_argument("--runs", type=lambda t: parse_int_list(t, "--runs", RUNS), help="runs per study, e.g. 10,30")
    sweep.add_argument("--iterations", type=lambda t: parse_int_list(t, "--iterations", ITERATIONS), help="iterations, e.g. 100,300")
    sweep.add_argument("--jobs", type=_positive_int, default=1, help="local worker processes")
    sweep.add_argument("--scheduler", type=_scheduler, help="address of a Dask distributed scheduler (tcp://host:8786)")
    sweep.add_argument("--out", type=_directory, default=Path("results") / "sweep", help="output directory (default: results/sweep)")
    sweep.add_argument("--rrd", action="store_true", help="also write each study's trials.rrd")
    sweep.add_argument("--no-figures", action="store_true", help="do not draw each study's figures (*.png)")
    sweep.add_argument("--quiet", action="store_true", help="no progress lines")
    return parser


def _scheduler(text: str) -> str:
    """A Dask scheduler's address, [tcp://]host:port."""
    if not re.fullmatch(r"(?:(?:tcp|tls|ws|wss|ucx)://)?(?:[^\s:/\[\]]+|\[[0-9A-Fa-f:.]+\]):\d+", text):  # ([::1]: IPv6)
        raise argparse.ArgumentTypeError(f"a scheduler's address is [tcp://]host:port (or tls://, ws://, wss://, ucx://), "
                                         f"e.g. tcp://localhost:8786; got {text!r}")
    return text


def run_sweep_command(args: argparse.Namespace) -> list[dict]:
    paths = args.scene or [DEFAULT_SCENE]
    scenes = _distinct_scenes(paths)  # a bad scene fails here, before any study starts
    return run_sweep(grid(args.study, paths, args.seeds, args.runs or [None], args.iterations or [None]), args.out,
                     jobs=args.jobs, scheduler=args.scheduler, rrd=args.rrd, figures=not args.no_figures, quiet=args.quiet,
                     scenes=scenes)


def run_command(args: argparse.Namespace) -> tuple[Summary | GeneralizeSummary, Path]:
    """Run (or resume) the study the arguments name; its summary and output directory."""
    study = registry.get(args.study)
    if args.resume is not None:
        given = [f"--{name.replace('_', '-')}" for name in RESUME_CONFLICTS if getattr(args, name) is not None and getattr(args, name) is not False]
        if study.options_from_arguments(args) != study.Options():
            given.append("the study's own options")
        if given:
            raise OptionError(f"--resume {args.resume} reads the study's settings from that directory; do not also give {', '.join(given)}")
        record = read_spec(args.resume)
        if record["study"] != args.study:
            raise ResumeError(f"--resume {args.resume}: that directory holds a {record['study']!r} study, not {args.study!r}")
        spec, out, scene = spec_from_record(record, study.options_from_record(record["options"])), args.resume, None
    else:
        path = args.scene or DEFAULT_SCENE
        scene = registry.load_scene(path)  # every section checked, not only this study's
        spec = StudySpec(args.study, path, args.demo, args.seed or 0, args.runs, args.iterations,
                         reward_components=args.reward_components, urdf=args.urdf, tool_frame=args.tool_frame or "tool",
                         options=study.options_from_arguments(args), rule=args.rule)
        out = args.out or Path("results") / args.study
    if args.scheduler is not None and args.jobs != 1:
        raise OptionError("--scheduler runs a chunk of runs per worker thread of the cluster; do not also give --jobs")
    try:
        summary = run_study(study, spec, out, scene=scene, rrd=not args.no_rrd, figures=not args.no_figures, jobs=args.jobs,
                            quiet=args.quiet, resume=args.resume is not None, overwrite=args.overwrite,
                            parallel_outputs=not args.serial_outputs, scheduler=args.scheduler)
    except KeyboardInterrupt as stopped:  # Ctrl-C or SIGTERM while the study (or a part) was built, before its refinement takes them
        raise SetUpInterrupted(f"interrupted while the study was being set up; "
                               + (f"continue with --resume {out}" if resumable(out) else "nothing was kept: run it again"),
                               getattr(stopped, "signal_number", signal.SIGINT)) from None
    return summary, out


class SetUpInterrupted(Exception):
    """Ctrl-C or SIGTERM before a study's refinement began (exit status 128 + the signal, one line)."""

    def __init__(self, message: str, signal_number: int):
        super().__init__(message)
        self.signal_number = signal_number


# Options that a resume reads from the interrupted study's run.json, and so must not be given with it.
RESUME_CONFLICTS = ("runs", "iterations", "seed", "scene", "demo", "reward_components", "urdf", "tool_frame", "rule",
                    "out", "overwrite", "no_rrd", "no_figures")  # the outputs are those the study started with: a recording whole or absent


def _line(text: object) -> str:
    """A message as one line (a path may hold a newline)."""
    return str(text).replace("\n", "\\n")


def main(argv: list[str] | None = None) -> int:
    forget()
    try:
        with handling({signal.SIGTERM: terminate, signal.SIGINT: interrupt}):
            problem = current_directory_problem()  # (relative paths, and the worker processes, need it)
            if problem is not None:
                sys.stderr.write(f"ctxreward: error: {problem}\n")
                return 2
            try:
                parser = build_parser()  # finds every study, installed plug-ins too
            except InputError as error:
                sys.stderr.write(f"ctxreward: error: {_line(error)}\n")
                return 2
            return _run(parser.parse_args(argv))
    except KeyboardInterrupt as stopped:  # Ctrl-C or SIGTERM outside a study (compare, probe, a sweep's wait)
        number = getattr(stopped, "signal_number", signal.SIGINT)
        sys.stderr.write(f"ctxreward: interrupted ({signal.Signals(number).name}); run the command again\n")
        return 128 + int(number)
    finally:
        forget()


def _run(args: argparse.Namespace) -> int:
    try:
        if args.command == "demo":
            print(f"wrote {make_demo.run(args)}")
            return 0
        if args.command == "compare":
            paths = (args.scene or []) + (suite_scenes() if args.suite else []) or [DEFAULT_SCENE]
            scenes = _distinct_scenes(paths)
            specs = [StudySpec(args.study, path, None, args.seed, args.runs, args.iterations, reward_components=args.reward_components)
                     for path in paths]
            with OutputDirectory(args.out):  # one writer at a time; a file for --out is refused
                run_compare(registry.get(args.study), specs, args.out, args.methods, quiet=args.quiet, scenes=scenes,
                            scheduler=args.scheduler)
            print((args.out / "compare.md").read_text(), end="")
            return 0
        if args.command == "probe":
            path = args.scene or DEFAULT_SCENE
            setup = registry.get(args.study).build_setup(StudySpec(args.study, path), registry.load_scene(path))
            raise_received()  # (a signal lost in CasADi while the setup was built)
            with OutputDirectory(args.out):
                write_probe(probe(setup, args.rollouts, args.restarts, args.seed, args.step, args.against, args.objective,
                                  args.scheduler), args.out)
            print((args.out / "probe.md").read_text(), end="")
            return 0
        if args.command == "sweep":
            try:
                rows = run_sweep_command(args)
            except StudyInterrupted as interrupted:  # a cell, in this process: the sweep continues, not the cell alone
                sys.stderr.write(f"ctxreward: sweep interrupted ({signal.Signals(interrupted.signal_number).name}); its finished "
                                 f"and interrupted cells are kept: run the same command again to continue\n")
                return 128 + int(interrupted.signal_number)
            failed = [row for row in rows if row["error"]]
            print(f"{len(rows)} studies; table in {args.out / 'sweep.csv'} and {args.out / 'sweep.md'}")
            for row in failed:
                print(f"ctxreward: error: sweep cell {row['directory']} failed: {row['error']}", file=sys.stderr)
            return 1 if failed else 0
        summary, out = run_command(args)
    except StudyInterrupted as interrupted:
        sys.stderr.write(f"ctxreward: {interrupted}\n")
        return 128 + int(interrupted.signal_number)
    except SetUpInterrupted as interrupted:
        sys.stderr.write(f"ctxreward: {_line(interrupted)}\n")
        return 128 + int(interrupted.signal_number)
    except Exception as error:
        limit = limit_reached(error)  # the machine's limits (disk, files, memory): one line, and how to go on
        if limit is not None:
            where = (args.resume or args.out or Path("results") / args.study) if args.command == "study" else None
            again = f"--resume {where}" if where is not None and resumable(where) else "run the command again"
            sys.stderr.write(f"ctxreward: error: {_line(limit)}; every file is written whole or not at all: lift the "
                             f"limit, then {again}\n")
            return 2
        if not isinstance(error, InputError):
            raise  # a bug: its traceback
        sys.stderr.write(f"ctxreward: error: {_line(error)}\n")
        return 2
    sets = summary.sets if isinstance(summary, GeneralizeSummary) else [summary]
    print("\n".join(headline(s) for s in sets))
    if not args.quiet:
        print(f"results in {out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
