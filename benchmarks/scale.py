"""A study of many runs: time and memory against runs, the recording on.

The tip study at its shipped 300 iterations with 30 (the default), 300 and 3,000 runs, each the
``ctxreward study`` command in a fresh process (the cache warmed first): the study's wall time as
a ratio to the 30-run study's in the same run, the peak RSS of the largest process of the command's
tree (the study's, its output helper, its workers: ``os.wait4``'s ``ru_maxrss``), and the size of
``trials.rrd``. Exits with status 1 above a target (:data:`PEAK_MIB`, :data:`RATIO`).

Run with ``make bench`` (or ``python -m benchmarks.scale`` from the project root; ``--runs 30,300``
for a shorter run).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

PEAK_MIB = {300: 350.0, 3000: 600.0}  # peak RSS at most, MiB
RATIO = {300: (30, 7.0), 3000: (300, 11.0)}  # runs: (against the study of these runs, at most this many times its wall time)


def study(runs: int, out: str, cache: str) -> dict:
    """``ctxreward study tip --runs <runs>`` in a fresh process: its command wall time (s), its peak
    RSS (MiB, the largest process of its tree), its summary's wall time and its recording's size (MB)."""
    command = [sys.executable, "-m", "studies.cli", "study", "tip", "--runs", str(runs), "--out", out, "--quiet", "--overwrite"]
    start = time.perf_counter()
    process = subprocess.Popen(command, env={**os.environ, "CTXREWARD_CACHE": cache}, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(process.pid, 0)
    wall = time.perf_counter() - start
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(command)} failed (exit status {os.waitstatus_to_exitcode(status)})")
    with open(os.path.join(out, "summary.json")) as handle:
        summary = json.load(handle)
    return {"runs": runs, "command_s": wall, "study_s": summary["wall_time_s"], "timings": summary["timings_s"],
            "peak_mib": usage.ru_maxrss / 1024, "rrd_mb": os.path.getsize(os.path.join(out, "trials.rrd")) / 1e6}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.scale", description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default="30,300,3000", help="the studies' runs, comma-separated (default: 30,300,3000)")
    args = parser.parse_args(argv)
    sizes = sorted({int(r) for r in args.runs.split(",")})
    with tempfile.TemporaryDirectory() as scratch:
        cache = f"{scratch}/cache"
        study(1, f"{scratch}/warm", cache)  # compiles the kinematics and fits the mixtures: every study below loads them
        rows = {runs: study(runs, f"{scratch}/tip_{runs}", cache) for runs in sizes}
    print("| runs × iterations | study wall time (s) | ratio | target | peak RSS (MiB) | target | trials.rrd (MB) | command (s) "
          "| setup / refinement / outputs (s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    missed = []
    for runs, row in rows.items():
        against, most = RATIO.get(runs, (None, None))
        ratio = row["study_s"] / rows[against]["study_s"] if against in rows else None
        peak_target = PEAK_MIB.get(runs)
        parts = " / ".join(f"{row['timings'][k]:.1f}" for k in ("setup", "refinement", "outputs"))
        print(f"| {runs} × 300 | {row['study_s']:.1f} | {'—' if ratio is None else f'{ratio:.2f}× the {against}-run study'} "
              f"| {'—' if ratio is None else f'≤ {most:g}×'} | {row['peak_mib']:.0f} | {'—' if peak_target is None else f'≤ {peak_target:g}'} "
              f"| {row['rrd_mb']:.1f} | {row['command_s']:.1f} | {parts} |")
        if ratio is not None and ratio > most:
            missed.append(f"the {runs}-run study takes {ratio:.2f}× the {against}-run study's time, above {most:g}×")
        if peak_target is not None and row["peak_mib"] > peak_target:
            missed.append(f"the {runs}-run study's peak RSS is {row['peak_mib']:.0f} MiB, above {peak_target:g} MiB")
    if missed:
        raise SystemExit("targets missed: " + "; ".join(missed))


if __name__ == "__main__":
    main()
