"""Output helpers: the early-forked writers and their fallback."""

import errno
import os
import signal
import threading

import pytest

from studies.runner.run import run_study
from studies.outputs.io import Helpers, can_fork


def write(name):
    def task(payload):
        (payload / name).write_text(str(os.getpid()))
    return task


@pytest.mark.parametrize("serial", [False, True])
def test_every_task_runs_on_the_payload_and_a_failing_task_raises(tmp_path, serial):
    assert can_fork()
    ready = []
    with Helpers([write("a"), write("b")], ready=lambda: ready.append(1), parallel=not serial) as helpers:
        helpers.run(tmp_path, here=lambda: (tmp_path / "here").write_text("h"))
    pids = {(tmp_path / name).read_text() for name in "ab"}
    assert (tmp_path / "here").read_text() == "h"
    if serial:
        assert pids == {str(os.getpid())}
    else:  # two other processes: the helper and its fork
        assert len(pids) == 2 and str(os.getpid()) not in pids
    assert ready == []  # `ready` ran in the helper, not here

    def full(payload):
        raise OSError(errno.ENOSPC, "No space left on device", str(payload / "d"))

    def bug(payload):
        raise ZeroDivisionError("a bug")

    for task in (full, bug):  # the first or the second task, in the helper or in its fork
        for tasks in ([write("c"), task], [task, write("c")]):
            (tmp_path / "c").unlink(missing_ok=True)
            expected = OSError if task is full else ZeroDivisionError if serial else RuntimeError  # (a bug: its traceback printed)
            with pytest.raises(expected) as raised, \
                    Helpers(tasks, parallel=not serial) as helpers:
                helpers.run(tmp_path, here=lambda: (tmp_path / "after").write_text("a"))
            assert (tmp_path / "c").exists() or (serial and tasks[0] is task)  # (in turn, the failing first stops the rest)
            assert serial or (tmp_path / "after").exists()  # this process finished its part first
            if task is full:  # the disk full, raised here as if the task had run here: the command says it in one line
                assert raised.value.errno == errno.ENOSPC and raised.value.filename == str(tmp_path / "d")


def test_a_cancelled_helper_ends_without_running_its_tasks(tmp_path):
    helpers = Helpers([write("never")])
    process = helpers.process
    helpers.cancel()
    assert process is not None and process.exitcode == 0 and not (tmp_path / "never").exists()


def test_the_tasks_run_here_when_the_helper_was_killed(tmp_path):
    with Helpers([write("a"), write("b")], ready=None) as helpers:
        os.kill(helpers.process.pid, signal.SIGKILL)
        helpers.process.join()
        helpers.run(tmp_path)
    assert {(tmp_path / n).read_text() for n in "ab"} == {str(os.getpid())}


def test_no_fork_from_another_thread():
    seen = []
    thread = threading.Thread(target=lambda: seen.append(can_fork()))
    thread.start()
    thread.join()
    assert seen == [False]


@pytest.mark.slow
def test_a_study_writes_the_same_files_with_and_without_the_helper(tmp_path):
    """The helper forked before the refinement (shared trial log, figures in two processes) and the
    serial fallback write the same figures and arrays, and a recording with every trial."""
    from studies import registry
    from studies.outputs.recording import count_trials
    from studies.pipeline.setup import StudySpec

    study, spec = registry.get("tip"), StudySpec("tip", runs=3, iterations=6, seed=2)
    run_study(study, spec, tmp_path / "forked", quiet=True)
    run_study(study, spec, tmp_path / "serial", quiet=True, parallel_outputs=False)
    for name in ("results.npz", "returns.png", "rewards.png", "policy.png", "motion.png"):
        assert (tmp_path / "forked" / name).read_bytes() == (tmp_path / "serial" / name).read_bytes(), name
    assert sum(count_trials(tmp_path / "forked" / "trials.rrd").values()) == 3 * 6
    assert count_trials(tmp_path / "forked" / "trials.rrd") == count_trials(tmp_path / "serial" / "trials.rrd")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_waits_until_a_set_of_files_is_written(tmp_path, sig):
    """``deferred``: compare's and probe's files are written whole, then the command stops."""
    from studies.signals import Terminated, deferred, forget, terminate

    previous = signal.signal(signal.SIGTERM, terminate)  # as the command has it
    try:
        with pytest.raises(Terminated if sig == signal.SIGTERM else KeyboardInterrupt):
            with deferred():
                (tmp_path / "first").write_text("1")
                os.kill(os.getpid(), sig)  # between two files of one set
                (tmp_path / "second").write_text("2")
        assert (tmp_path / "second").read_text() == "2"
        assert signal.getsignal(signal.SIGTERM) is terminate  # the handlers are back
    finally:
        signal.signal(signal.SIGTERM, previous)
        forget()  # (as the command does when it ends: a later study in this process must not take the signal for its own)


def test_every_json_the_project_writes_is_strict(tmp_path):
    """NaN and infinity are refused when written and when read back, never bare tokens in a file."""
    from studies.outputs.schema import EditedSummary, read_json, read_summary, strict_json, with_digest

    for value in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(ValueError):
            with_digest({"x": value})
        with pytest.raises(ValueError):
            strict_json([value])
    for token in ("NaN", "Infinity", "-Infinity"):
        with pytest.raises(ValueError, match="is not a JSON number"):
            read_json(f'{{"x": {token}}}')
        (tmp_path / "summary.json").write_text(f'{{"x": {token}, "digest": "0"}}')
        with pytest.raises(EditedSummary, match="is damaged"):
            read_summary(tmp_path / "summary.json")
    assert read_json(strict_json({"x": 1.5, "y": None})) == {"x": 1.5, "y": None}


def _killed(payload):
    os.kill(os.getpid(), signal.SIGKILL)  # as the kernel's OOM killer does


def _short_of_memory(payload):
    raise MemoryError


@pytest.mark.parametrize("task, message", [(_killed, "the process writing the outputs was killed by SIGKILL"),
                                           (_short_of_memory, "the memory ran out")])
def test_a_helper_stopped_by_the_machines_limits_is_a_resource_error_not_a_bug(task, message):
    from studies.resources import ResourceError

    with pytest.raises(ResourceError, match=message):
        with Helpers([task]) as helpers:
            helpers.run(None)


def test_the_machines_limits_are_told_apart_from_bugs():
    from studies.resources import limit_reached

    def raised_while_handling(inner: BaseException, outer: BaseException) -> BaseException:
        try:
            try:
                raise inner
            except BaseException:
                raise outer
        except BaseException as error:
            return error

    # loky hides EMFILE behind an UnboundLocalError raised while handling it
    assert "too many open files" in limit_reached(raised_while_handling(OSError(errno.EMFILE, "Too many open files"),
                                                                        UnboundLocalError("child_r")))
    assert "File too large while writing x" in limit_reached(OSError(errno.EFBIG, "File too large", "x"))
    assert "No space left" in limit_reached(OSError(errno.ENOSPC, "No space left on device"))
    assert "memory ran out" in limit_reached(ImportError("libarrow.so: failed to map segment from shared object"))
    for bug in (ValueError("a bug"), OSError(errno.EACCES, "Permission denied"), ImportError("No module named 'x'")):
        assert limit_reached(bug) is None
