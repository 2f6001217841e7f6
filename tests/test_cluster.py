"""A study, a comparison and a probe on a Dask cluster started as a user starts one (`dask scheduler`,
`dask worker`, each a process of its own): the numbers of a local run, and the cluster's faults."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from studies import registry
from studies.outputs.recording import count_trials
from studies.pipeline.setup import StudySpec
from studies.runner.run import run_study

pytestmark = pytest.mark.slow  # a cluster of three processes, and studies on it
DASK = str(Path(sys.executable).with_name("dask"))
ROOT = Path(__file__).parents[1]


class Cluster:
    """A scheduler and ``workers`` workers (one thread each, no nanny: a killed worker stays dead)."""

    def __init__(self, workers: int, directory: Path):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        self.address = f"tcp://127.0.0.1:{port}"
        environment = {**os.environ, "PYTHONPATH": str(ROOT)}  # the scheduler unpickles the tasks: it needs the package too
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": environment, "cwd": directory}
        self.scheduler = subprocess.Popen([DASK, "scheduler", "--port", str(port), "--dashboard-address", ":0"], **quiet)
        self.workers = [subprocess.Popen([DASK, "worker", self.address, "--nthreads", "1", "--no-nanny"], **quiet)
                        for _ in range(workers)]
        from distributed import Client

        deadline = time.monotonic() + 120
        while True:
            try:
                with Client(self.address, timeout=5) as client:
                    client.wait_for_workers(workers, timeout=max(1, deadline - time.monotonic()))
                    return
            except OSError:
                if time.monotonic() > deadline:
                    self.stop()
                    raise

    def stop(self) -> None:
        for process in (*self.workers, self.scheduler):
            if process.poll() is None:
                process.kill()
            process.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    running = Cluster(2, tmp_path_factory.mktemp("cluster"))
    yield running
    running.stop()


def ctxreward(*arguments, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "studies.cli", *arguments], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


def same_results(one: Path, other: Path) -> None:
    """The two studies' results.npz bit for bit, and their summaries' numbers."""
    with np.load(one / "results.npz") as a, np.load(other / "results.npz") as b:
        assert sorted(a) == sorted(b)
        for name in a:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    first, second = (json.loads((p / "summary.json").read_text()) for p in (one, other))
    for key in ("return", "viapoint_distance", "contact_free", "claims", "module_stretch"):
        assert first[key] == second[key], key


def test_a_study_on_the_cluster_has_the_numbers_of_a_local_run(cluster, tmp_path):
    spec = StudySpec("tip", runs=4, iterations=30, seed=3)
    run_study(registry.get("tip"), spec, tmp_path / "local", figures=False, quiet=True)
    done = ctxreward("study", "tip", "--runs", "4", "--iterations", "30", "--seed", "3", "--no-figures", "--quiet",
                     "--scheduler", cluster.address, "--out", str(tmp_path / "cluster"))
    assert done.returncode == 0, done.stderr
    same_results(tmp_path / "local", tmp_path / "cluster")
    assert sum(count_trials(tmp_path / "cluster" / "trials.rrd").values()) == 4 * 30  # the workers' trials, recorded here
    assert not (tmp_path / "cluster" / ".checkpoint").exists()


def test_compare_and_probe_on_the_cluster_give_the_numbers_of_a_local_run(cluster, tmp_path):
    common = ["--runs", "1", "--iterations", "4", "--quiet"]
    for where, extra in (("local", []), ("cluster", ["--scheduler", cluster.address])):
        done = ctxreward("compare", "--suite", *common, "--out", str(tmp_path / f"compare_{where}"), *extra)
        assert done.returncode == 0, done.stderr
        done = ctxreward("probe", "--rollouts", "24", "--restarts", "2", "--out", str(tmp_path / f"probe_{where}"), *extra)
        assert done.returncode == 0, done.stderr
    tables = [json.loads((tmp_path / f"compare_{where}" / "compare.json").read_text()) for where in ("local", "cluster")]
    for table in tables:
        for scene in table["scenes"]:
            for row in scene["methods"].values():
                row.pop("seconds")  # (the one number that is a measurement)
    assert tables[0] == tables[1] and len(tables[0]["scenes"]) >= 6
    assert (tmp_path / "probe_local" / "probe.json").read_text() == (tmp_path / "probe_cluster" / "probe.json").read_text()


def test_a_study_imports_nothing_of_dask_without_a_scheduler(tmp_path):
    code = ("import sys; from studies.cli import main; rc = main(sys.argv[1:]); "
            "assert not [m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')], 'dask imported'; sys.exit(rc)")
    done = subprocess.run([sys.executable, "-c", code, "study", "tip", "--runs", "2", "--iterations", "2", "--jobs", "2", "--quiet",
                           "--no-figures", "--out", str(tmp_path)], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 0, done.stderr


def wait_for_checkpoint(out: Path, process: subprocess.Popen) -> None:
    for _ in range(1200):
        if list((out / ".checkpoint").glob("chunk_*.pkl")) or process.poll() is not None:
            return
        time.sleep(0.1)


def test_a_worker_killed_loses_nothing_and_a_scheduler_gone_is_one_line_that_resumes(tmp_path):
    """A worker killed mid-study: Dask gives its chunk to the other worker, which continues it from
    its checkpoint, and the study ends with the numbers of an uninterrupted run. The scheduler killed
    mid-study: one line within seconds; --resume (here without a cluster) finishes it with those numbers."""
    spec = StudySpec("tip", runs=4, iterations=300, seed=4)
    run_study(registry.get("tip"), spec, tmp_path / "local", figures=False, quiet=True)
    arguments = ["study", "tip", "--runs", "4", "--iterations", "300", "--seed", "4", "--no-figures", "--quiet"]
    cluster = Cluster(2, tmp_path)
    try:
        out = tmp_path / "worker_killed"
        study = subprocess.Popen([sys.executable, "-m", "studies.cli", *arguments, "--scheduler", cluster.address, "--out", str(out)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
        wait_for_checkpoint(out, study)
        cluster.workers[0].send_signal(signal.SIGKILL)
        _, stderr = study.communicate(timeout=300)
        assert study.returncode == 0, stderr
        same_results(tmp_path / "local", out)
        assert sum(count_trials(out / "trials.rrd").values()) == 4 * 300

        out = tmp_path / "scheduler_gone"
        study = subprocess.Popen([sys.executable, "-m", "studies.cli", *arguments, "--scheduler", cluster.address, "--out", str(out)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
        wait_for_checkpoint(out, study)
        cluster.scheduler.send_signal(signal.SIGKILL)
        gone = time.monotonic()
        _, stderr = study.communicate(timeout=120)
        if study.returncode != 0:  # (else it had every chunk back before it saw the scheduler gone)
            assert time.monotonic() - gone < 15
            assert study.returncode == 2 and stderr.count("\n") == 1, stderr
            assert "went away during the study" in stderr and f"continue with --resume {out}" in stderr
            cluster.stop()  # (the worker left ends its chunk at its next checkpoint, when it finds the scheduler gone)
            resumed = ctxreward("study", "tip", "--resume", str(out), "--quiet")
            assert resumed.returncode == 0, resumed.stderr
        same_results(tmp_path / "local", out)
    finally:
        cluster.stop()
