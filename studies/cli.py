"""The ``ctxreward`` command.

    ctxreward study tip        [--runs R] [--iterations I] [--seed S] [--scene FILE] [--demo FILE] [--out DIR] [--no-rrd] [--jobs N] [--quiet]
    ctxreward study generalize [--viapoints "x,y,z;x,y,z;x,y,z"] ... (same options)
    ctxreward study midpoint   [--point 1.5] ... (same options)
    ctxreward sweep --study tip --seeds 0,1,2 [--scene A.toml --scene B.toml] [--runs 10,30] [--iterations 100,300]
                    [--jobs N | --scheduler ADDRESS] [--out DIR] [--rrd]

Bad input (scene, demonstration, via-point string, URDF, option values) exits with status 2 and
one line saying what is wrong.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from studies.scene import DEFAULT_SCENE


class InputError(ValueError):
    """Bad command-line input."""


def parse_viapoints(text: str) -> tuple:
    """``"x,y,z;x,y,z"`` → ((x, y, z), ...) in metres (demonstration coordinates)."""
    points = []
    for i, part in enumerate(text.split(";")):
        values = part.split(",")
        try:
            point = tuple(float(v) for v in values)
        except ValueError:
            point = ()
        if len(point) != 3 or not np.all(np.isfinite(point)):
            raise InputError(f"--viapoints: point {i + 1} {part.strip()!r} is not three numbers x,y,z (expected \"x,y,z;x,y,z;...\")")
        points.append(point)
    return tuple(points)


def parse_int_list(text: str, what: str, minimum: int) -> list[int]:
    """``"0,1,2"`` or ``"0-4"`` → a list of integers ≥ ``minimum``."""
    values: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part.strip()[1:]:
                first, last = part.split("-", 1)
                values += list(range(int(first), int(last) + 1))
            else:
                values.append(int(part))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be integers like 0,1,2 or 0-4, got {text!r}") from None
    if not values or min(values) < minimum:
        raise argparse.ArgumentTypeError(f"{what} must be integers >= {minimum}, got {text!r}")
    return values


def _integer_at_least(minimum: int, kind: str):
    """An argparse type: an integer ≥ ``minimum`` (``kind`` names it in the error)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"expected a {kind} integer, got {text!r}")
        return value

    return parse


_positive_int = _integer_at_least(1, "positive")
_non_negative_int = _integer_at_least(0, "non-negative")


def _reward_components(text: str) -> int | str:
    if text in ("auto", "dirichlet"):
        return text
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a number of components, 'auto' or 'dirichlet', got {text!r}")
    return value


def _arc(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an arc parameter (a number in (0, n]), got {text!r}") from None
    if not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite arc parameter, got {text!r}")
    return value


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, status 2, no usage dump
        sys.stderr.write(f"ctxreward: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ctxreward", description="Skill transfer by context-dependent rewards.")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    study = commands.add_parser("study", help="run one of the paper's studies")
    kinds = study.add_subparsers(dest="study", required=True, parser_class=_Parser)
    for name, helptext in (
        ("tip", "tip via-points (Sections IV-A, IV-B)"),
        ("generalize", "displaced via-points (Section IV-C)"),
        ("midpoint", "tip-locked nullspace mid-point (Section IV-D)"),
    ):
        sub = kinds.add_parser(name, help=helptext)
        sub.add_argument("--runs", type=_positive_int, help="independent runs (default: the scene's)")
        sub.add_argument("--iterations", type=_positive_int, help="iterations per run (default: the scene's)")
        sub.add_argument("--seed", type=_non_negative_int, default=0)
        sub.add_argument("--scene", type=Path, default=DEFAULT_SCENE, help="scene TOML file")
        sub.add_argument("--demo", type=Path, help="WAM joint trajectory CSV (default: the scene's)")
        sub.add_argument("--reward-components", type=_reward_components,
                         help="K^r: a number, 'auto' (by BIC) or 'dirichlet' (default: the scene's)")
        sub.add_argument("--urdf", type=Path, help="the demonstrator's URDF (default: the shipped WAM 7-DOF)")
        sub.add_argument("--tool-frame", default="tool", help="its end-effector frame (default: tool)")
        sub.add_argument("--out", type=Path, help=f"output directory (default: results/{name})")
        sub.add_argument("--no-rrd", action="store_true", help="do not write trials.rrd")
        sub.add_argument("--jobs", type=_positive_int, default=1, help="worker processes for the runs")
        sub.add_argument("--quiet", action="store_true", help="no progress bar")
        sub.add_argument("--resume", type=Path, metavar="OUT",
                         help="continue the interrupted study in OUT (its settings are read from OUT)")
        if name == "generalize":
            sub.add_argument("--viapoints", type=str, help='one displaced set "x,y,z;x,y,z;x,y,z" (default: the scene\'s sets); '
                                                        'write --viapoints="-0.1,..." when it starts with a minus sign')
        if name == "midpoint":
            sub.add_argument("--point", type=_arc, help="arc parameter s of the tracked body point (default: the scene's)")
    compare = commands.add_parser("compare", help="the paper's method against a context-free ablation and CMA-ES")
    compare.add_argument("--scene", type=Path, default=DEFAULT_SCENE)
    compare.add_argument("--runs", type=_positive_int)
    compare.add_argument("--iterations", type=_positive_int, help="rollouts per run (the same budget for every method)")
    compare.add_argument("--seed", type=_non_negative_int, default=0)
    compare.add_argument("--reward-components", type=_reward_components)
    compare.add_argument("--out", type=Path, default=Path("results") / "compare")
    compare.add_argument("--quiet", action="store_true")
    sweep = commands.add_parser("sweep", help="run a grid of studies (seeds × scenes × settings)")
    sweep.add_argument("--study", choices=["tip", "midpoint"], default="tip")
    sweep.add_argument("--seeds", type=lambda t: parse_int_list(t, "--seeds", 0), default=[0])
    sweep.add_argument("--scene", type=Path, action="append", help="scene file (repeat for several; default: the paper's)")
    sweep.add_argument("--runs", type=lambda t: parse_int_list(t, "--runs", 1), help="runs per study, e.g. 10,30")
    sweep.add_argument("--iterations", type=lambda t: parse_int_list(t, "--iterations", 1), help="iterations, e.g. 100,300")
    sweep.add_argument("--jobs", type=_positive_int, default=1, help="local worker processes")
    sweep.add_argument("--scheduler", help="address of a Dask distributed scheduler (tcp://host:8786)")
    sweep.add_argument("--out", type=Path, default=Path("results") / "sweep")
    sweep.add_argument("--rrd", action="store_true", help="also write each study's trials.rrd")
    sweep.add_argument("--quiet", action="store_true")
    return parser


def run_sweep_command(args: argparse.Namespace) -> list[dict]:
    from studies.scene import load_scene
    from studies.sweep import grid, run_sweep

    scenes = args.scene or [DEFAULT_SCENE]
    for scene in scenes:
        load_scene(scene)  # a bad scene fails here, before any study starts
    specs = grid(args.study, scenes, args.seeds, args.runs or [None], args.iterations or [None])
    return run_sweep(specs, args.out, jobs=args.jobs, scheduler=args.scheduler, rrd=args.rrd, quiet=args.quiet)


def run_command(args: argparse.Namespace) -> dict:
    from studies.spec import StudySpec

    if args.resume is not None:
        from studies.checkpoint import read_spec, spec_from_record

        record = read_spec(args.resume)
        if record["study"] != args.study:
            raise InputError(f"--resume {args.resume}: that directory holds a {record['study']!r} study, not {args.study!r}")
        spec, out = spec_from_record(record), args.resume
    else:
        spec = StudySpec(args.study, args.scene, args.demo, args.seed, args.runs, args.iterations,
                         reward_components=args.reward_components, urdf=args.urdf, tool_frame=args.tool_frame)
        out = args.out or Path("results") / args.study
    options = {"rrd": not args.no_rrd, "jobs": args.jobs, "quiet": args.quiet, "resume": args.resume is not None}
    if args.study == "generalize":
        from studies.generalize import run_generalize

        if args.resume is not None:
            sets = record["viapoint_sets"]
        else:
            sets = [parse_viapoints(args.viapoints)] if args.viapoints else None
        return run_generalize(spec, out, sets, **options)
    if args.study == "midpoint" and args.point is not None and args.resume is None:
        spec = spec.with_(point=args.point)
    from studies.run import run_study

    return run_study(spec, out, **options)


def headline(summary: dict) -> str:
    if "sets" in summary:
        return "\n".join(headline(s) for s in summary["sets"])
    c = summary["claims"]
    text = (
        f"{summary['study']}: {summary['runs']} runs × {summary['iterations']} iterations in {summary['wall_time_s']:.1f} s; "
        f"improved {c['runs_improved']}/{summary['runs']}, closer than demo {c['runs_closer_than_demo']}/{summary['runs']}, "
        f"closer than initial {c['runs_closer_than_initial']}/{summary['runs']}, contact-free {c['runs_contact_free']}/{summary['runs']}"
    )
    if "tip_drift" in summary:
        from studies.results import drift_text

        text += f"; drift of the locked task {drift_text(summary['tip_drift'])}"
    return text


def main(argv: list[str] | None = None) -> int:
    from kinematics.compiled import jit_available  # noqa: F401  (fail early on a broken install)

    from studies.run import StudyInterrupted

    args = build_parser().parse_args(argv)
    try:
        if args.command == "compare":
            from studies.compare import run_compare
            from studies.spec import StudySpec

            spec = StudySpec("tip", args.scene, None, args.seed, args.runs, args.iterations, reward_components=args.reward_components)
            run_compare(spec, args.out, quiet=args.quiet)
            print((args.out / "compare.md").read_text(), end="")
            return 0
        if args.command == "sweep":
            rows = run_sweep_command(args)
            print(f"{len(rows)} studies; table in {args.out / 'sweep.csv'} and {args.out / 'sweep.md'}")
            return 0
        summary = run_command(args)
    except StudyInterrupted as interrupted:
        sys.stderr.write(f"ctxreward: {interrupted}\n")
        return 128 + int(interrupted.signal_number)
    except (ValueError, FileNotFoundError) as error:
        sys.stderr.write(f"ctxreward: error: {error}\n")
        return 2
    print(headline(summary))
    if args.out is None and not args.quiet:
        print(f"results in results/{args.study}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
