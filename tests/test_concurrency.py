"""One writer per output directory, whatever races: the lock is taken before anything counts as
made, a command that did not take it never removes it, and --overwrite clears no directory that
another process is writing, at any depth."""

import multiprocessing
import os
import time

import pytest

from studies.runner.outdir import LOCK, OutputDirectory, OutputError

RACES = 16
pytestmark = pytest.mark.slow  # real processes racing, many times


def _contend(out: str, start: float, hold: float, results) -> None:
    """Wait for ``start`` (a time.monotonic value), then take ``out`` and hold it ``hold`` seconds."""
    while time.monotonic() < start:
        pass
    try:
        with OutputDirectory(out) as directory:
            results.put(("took", os.getpid()))
            time.sleep(hold)
            directory.prepare(resume=False, overwrite=False)
    except OutputError as error:
        results.put(("refused", str(error)))


def _lock_is_held(out) -> bool:
    import fcntl

    with open(out / LOCK) as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        return False


def test_two_processes_racing_for_a_new_out_one_writes_and_the_lock_survives_the_loser(tmp_path):
    context = multiprocessing.get_context("fork")
    for attempt in range(RACES):
        out = tmp_path / f"race{attempt}" / "out"
        results = context.Queue()
        start = time.monotonic() + 0.2
        racers = [context.Process(target=_contend, args=(str(out), start, 0.3, results)) for _ in range(2)]
        for racer in racers:
            racer.start()
        outcomes = sorted(results.get(timeout=30) for _ in racers)
        assert [kind for kind, _ in outcomes] == ["refused", "took"], outcomes
        assert "is being written by" in outcomes[0][1]  # (the winner may not have written its name yet)
        assert (out / LOCK).is_file() and _lock_is_held(out)  # the loser left the winner's lock alone
        with pytest.raises(OutputError, match="being written by"):  # a third writer, with --overwrite too
            with OutputDirectory(out) as third:
                third.prepare(resume=False, overwrite=True)
        for racer in racers:
            racer.join(timeout=30)
        assert not _lock_is_held(out)


def test_overwrite_refuses_a_directory_holding_one_that_is_being_written(tmp_path):
    outer, inner = tmp_path / "A", tmp_path / "A" / "deep" / "B"
    with OutputDirectory(outer) as directory:
        (outer / "summary.json").write_text("{}")  # a finished study (made here: the marker)
    context = multiprocessing.get_context("fork")
    results = context.Queue()
    writer = context.Process(target=_contend, args=(str(inner), time.monotonic(), 3.0, results))
    writer.start()
    assert results.get(timeout=30)[0] == "took"
    (inner / "run.json").write_text("B's")
    with pytest.raises(OutputError, match=r"deep/B, which is being written by process"):
        with OutputDirectory(outer) as directory:
            directory.prepare(resume=False, overwrite=True)
    assert (inner / "run.json").read_text() == "B's" and _lock_is_held(inner)
    writer.join(timeout=30)
    with OutputDirectory(outer) as directory:  # B finished: now it may go
        directory.prepare(resume=False, overwrite=True)
    assert not (outer / "deep").exists()
