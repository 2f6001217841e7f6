"""Output helpers: the forked writer and its fallback."""

import threading

import pytest

from studies.io import can_fork, concurrently


@pytest.mark.parametrize("serial", [False, True])
def test_both_parts_run_and_a_failing_child_raises(tmp_path, monkeypatch, serial):
    if serial:
        monkeypatch.setenv("CTXREWARD_SERIAL_OUTPUTS", "1")
    assert can_fork() is (not serial)
    concurrently(lambda: (tmp_path / "child").write_text("c"), lambda: (tmp_path / "here").write_text("h"))
    assert (tmp_path / "child").read_text() == "c" and (tmp_path / "here").read_text() == "h"

    def fails():
        raise OSError("disk full")

    with pytest.raises(OSError if serial else RuntimeError):
        concurrently(fails, lambda: (tmp_path / "after").write_text("a"))
    assert serial or (tmp_path / "after").exists()  # this process finished its part before reporting the child's failure


def test_no_fork_from_another_thread():
    seen = []
    thread = threading.Thread(target=lambda: seen.append(can_fork()))
    thread.start()
    thread.join()
    assert seen == [False]
