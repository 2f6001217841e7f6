"""joblib's workers without joblib's lines: a command's tasks run in parallel, their results in order,
and the command's own progress line as each comes (joblib's verbose lines, its backend's name among
them, are not the command's to print). The study's chunks and the sweep's cells both run so."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TypeVar

from joblib import Parallel

Result = TypeVar("Result")


def in_parallel(tasks: Iterable, jobs: int, line: Callable[[int, Result], str] | None = None) -> list[Result]:
    """The results of joblib's ``delayed`` tasks on ``jobs`` workers (-1: the backend's, e.g. a Dask
    cluster's, under ``joblib.parallel_config``), in the tasks' order; ``line(done, result)``: the
    line printed as the ``done``-th result comes (None: nothing printed)."""
    results: list[Result] = []
    for result in Parallel(n_jobs=jobs, return_as="generator")(tasks):
        results.append(result)
        if line is not None:
            print(line(len(results), result), flush=True)
    return results
