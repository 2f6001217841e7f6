"""The ``ctxreward`` command.

    ctxreward study tip        [--runs R] [--iterations I] [--seed S] [--scene FILE] [--demo FILE] [--out DIR] [--no-rrd] [--jobs N] [--quiet]
    ctxreward study generalize [--viapoints "x,y,z;x,y,z;x,y,z"] ... (same options)
    ctxreward study midpoint   [--point 1.5] ... (same options)

Bad input (scene, demonstration, via-point string, URDF, option values) exits with status 2 and
one line saying what is wrong.
"""

from __future__ import annotations

import argparse
import json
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


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {value}")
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
        sub.add_argument("--out", type=Path, help=f"output directory (default: results/{name})")
        sub.add_argument("--no-rrd", action="store_true", help="do not write trials.rrd")
        sub.add_argument("--jobs", type=_positive_int, default=1, help="worker processes for the runs")
        sub.add_argument("--quiet", action="store_true", help="no progress bar")
        sub.add_argument("--resume", type=Path, metavar="OUT",
                         help="continue the interrupted study in OUT (its settings are read from OUT)")
        if name == "generalize":
            sub.add_argument("--viapoints", type=str, help='one displaced set "x,y,z;x,y,z;x,y,z" (default: the scene\'s sets)')
        if name == "midpoint":
            sub.add_argument("--point", type=_arc, help="arc parameter s of the tracked body point (default: the scene's)")
    return parser


def run_command(args: argparse.Namespace) -> dict:
    from studies.spec import StudySpec

    if args.resume is not None:
        from studies.checkpoint import read_spec, spec_from_record

        record = read_spec(args.resume)
        if record["study"] != args.study and not (args.study == "generalize" and record["study"] == "generalize"):
            raise InputError(f"--resume {args.resume}: that directory holds a {record['study']!r} study, not {args.study!r}")
        spec, out = spec_from_record(record), args.resume
    else:
        spec = StudySpec(args.study, args.scene, args.demo, args.seed, args.runs, args.iterations)
        out = args.out or Path("results") / args.study
    options = {"rrd": not args.no_rrd, "jobs": args.jobs, "quiet": args.quiet, "resume": args.resume is not None}
    if args.study == "generalize":
        from studies.generalize import run_generalize

        sets = parse_viapoints(args.viapoints) if getattr(args, "viapoints", None) else None
        if args.resume is not None:
            sets = record.get("viapoint_sets")
        return run_generalize(spec, out, [sets] if sets and args.resume is None else sets, **options)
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
