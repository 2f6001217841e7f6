"""Research workflow: interrupted studies keep what they finished and resume to identical numbers."""

import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from kinematics.wam_urdf import URDF_PATH
from studies.outputs.recording import count_trials
from studies.pipeline.scene import DEFAULT_SCENE
from studies.runner.chunks import CHECKPOINT_EVERY

pytestmark = pytest.mark.slow  # every test here runs studies (most in a new process) or a Dask cluster

DEMO = DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv"
ITERATIONS = 800  # the signal comes at iteration 50: 750 iterations (~2 s of a worker's time) before the study could finish


def start_study(out, *options):
    return subprocess.Popen(
        [sys.executable, "-m", "studies.cli", "study", "tip", "--out", str(out), "--quiet", "--runs", "4",
         "--iterations", str(ITERATIONS), "--seed", "2", *options],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def checkpointed(out, chunk):
    """The iterations a chunk's checkpoint holds (0 before its first); its file is replaced atomically."""
    path = out / ".checkpoint" / f"chunk_{chunk}.pkl"
    return pickle.loads(path.read_bytes())["progress"].iteration if path.exists() else 0


def wait_for_checkpoint(out, process, chunks, iterations=CHECKPOINT_EVERY, seconds=60):
    """Until every chunk (one per job) has saved a checkpoint of at least ``iterations`` (default: its first)."""
    deadline = time.monotonic() + seconds
    while not all(checkpointed(out, k) >= iterations for k in range(chunks)):
        assert process.poll() is None, process.stderr.read()
        assert time.monotonic() < deadline, f"no checkpoint of {iterations} iterations from every chunk in {seconds} s"
        time.sleep(0.05)  # the polling interval, not a wait for anything


def children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def test_kill_9_leaves_no_worker_writing_and_no_lock_held(tmp_path):
    """After kill -9 of a --jobs 2 study its workers stop within a second or two, nothing more is
    written to its checkpoints, and its lock is free at once (the output helper does not keep it)."""
    import fcntl

    out = tmp_path / "killed"
    process = start_study(out, "--jobs", "2", "--no-rrd", "--no-figures")
    wait_for_checkpoint(out, process, 2)
    workers = children(process.pid)
    assert len(workers) >= 2
    process.kill()
    process.wait(timeout=10)
    with open(out / ".ctxreward.lock") as lock:  # free at once: taken without waiting
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    deadline = time.monotonic() + 10
    while any(Path(f"/proc/{pid}").exists() and "zombie" not in Path(f"/proc/{pid}/status").read_text() for pid in workers):
        assert time.monotonic() < deadline, "a worker outlived its study by 10 s"
        time.sleep(0.05)  # the polling interval
    written = {p: p.stat().st_mtime_ns for p in (out / ".checkpoint").iterdir()}
    time.sleep(1.0)  # nothing may change from here on: no worker is left to write
    assert {p: p.stat().st_mtime_ns for p in (out / ".checkpoint").iterdir()} == written


def test_kill_9_of_a_sweep_leaves_no_worker_running(tmp_path):
    """The cells of a --jobs 2 sweep run in joblib's workers: they end with the sweep (an orphan kept
    writing its cells, and the same sweep run again failed on their locks)."""
    out = tmp_path / "sweep"
    command = [sys.executable, "-m", "studies.cli", "sweep", "--seeds", "0-3", "--runs", "2", "--iterations", str(ITERATIONS),
               "--out", str(out), "--no-figures", "--quiet", "--jobs", "2"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while len(list(out.glob("*/.checkpoint/chunk_0.pkl"))) < 2:  # two cells under way
        assert process.poll() is None, process.stderr.read()
        assert time.monotonic() < deadline, "no two cells under way in 60 s"
        time.sleep(0.05)  # the polling interval
    workers = children(process.pid)
    process.kill()
    process.wait(timeout=10)
    deadline = time.monotonic() + 10
    while any(Path(f"/proc/{pid}").exists() and "zombie" not in Path(f"/proc/{pid}/status").read_text() for pid in workers):
        assert time.monotonic() < deadline, "a worker outlived its sweep by 10 s"
        time.sleep(0.05)  # the polling interval


def snapshot(directory):
    """Every file under ``directory`` (but its lock) with its size and modification time."""
    return sorted((str(p.relative_to(directory)), p.stat().st_size, p.stat().st_mtime_ns) for p in directory.rglob("*") if p.name != ".ctxreward.lock")


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """summary.json of the study that ``start_study`` runs, uninterrupted (the same for every signal and --jobs)."""
    reference = tmp_path_factory.mktemp("straight") / "reference"
    process = start_study(reference, "--no-rrd", "--no-figures")
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 0, stderr
    return json.loads((reference / "summary.json").read_text())


@pytest.mark.parametrize("sig, jobs", [(signal.SIGTERM, "1"), (signal.SIGINT, "2")])
def test_interrupted_study_is_valid_and_resumes_to_the_same_numbers(tmp_path, capsys, sig, jobs, straight):
    out = tmp_path / "interrupted"
    process = start_study(out, "--jobs", jobs, "--no-figures")  # (the resume keeps to it)
    # well past the first checkpoint (what a fixed sleep used to hope for): the resume then reads more than
    # one saved block of trials per chunk
    wait_for_checkpoint(out, process, int(jobs), iterations=2 * CHECKPOINT_EVERY)
    process.send_signal(sig)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 128 + sig, stderr
    assert "--resume" in stderr and "Traceback" not in stderr

    partial = json.loads((out / "summary.json").read_text())
    done = partial["iterations_done"]
    assert partial["partial"] is True and 2 * CHECKPOINT_EVERY <= done < ITERATIONS
    assert len(partial["return"]["curve_mean"]) == done
    assert sum(count_trials(out / "trials.rrd").values()) == 4 * done  # closed, with its footer
    assert f"partial, interrupted after {done} iterations" in (out / "report.md").read_text().splitlines()[0]

    if jobs == "2":  # a block of chunk 1's recorded trials lost: refused before chunk 0 refines again, nothing written
        from studies.cli import main

        damaged = tmp_path / "damaged"
        shutil.copytree(out, damaged)
        sorted((damaged / ".checkpoint").glob("chunk_1.trials_*.npy"))[0].unlink()
        before = snapshot(damaged)
        assert main(["study", "tip", "--resume", str(damaged), "--jobs", "1", "--quiet"]) == 2
        assert "(chunk 1), so its recording would lack them" in capsys.readouterr().err and snapshot(damaged) == before

    other_jobs = "1" if jobs == "2" else "2"  # the numbers do not depend on --jobs, a resume's neither
    resumed = subprocess.run([sys.executable, "-m", "studies.cli", "study", "tip", "--resume", str(out), "--jobs", other_jobs],
                             capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    assert resumed.stdout.splitlines()[-1] == f"results in {out}/"  # where the resumed study is, not results/tip/
    a, b = json.loads((out / "summary.json").read_text()), straight
    assert a["partial"] is False and a["iterations_done"] == ITERATIONS
    for key in ("return", "viapoint_distance", "contact_free", "claims"):
        assert a[key] == b[key]
    assert sum(count_trials(out / "trials.rrd").values()) == 4 * ITERATIONS
    assert not (out / ".checkpoint").exists()


@pytest.fixture
def unfinished(tmp_path, monkeypatch):
    """A small tip study whose checkpoint was kept, as an interrupted study's is (it resumes at its end)."""
    from studies import registry
    from studies.pipeline.setup import StudySpec
    from studies.runner import checkpoint
    from studies.runner.run import run_study

    out = tmp_path / "unfinished"
    with monkeypatch.context() as patch:
        patch.setattr(checkpoint, "clear", lambda out: None)
        run_study(registry.get("tip"), StudySpec("tip", runs=2, iterations=4, seed=1), out, rrd=False, figures=False, quiet=True)
    return out


def test_a_resume_refuses_when_the_rule_would_now_mean_other_settings(unfinished, capsys, monkeypatch):
    """run.json keeps the rule's text and every setting; a rule whose meaning changed since (here:
    the tip preset's γ made 3) is refused, naming both."""
    from dataclasses import replace

    from studies.cli import main
    from studies.pipeline import rule

    record = json.loads((unfinished / ".checkpoint" / "run.json").read_text())
    assert record["rule"] == "tip" and record["update_rule"]["nullspace_exploration"] == 10.0
    tip = rule.PRESETS["tip"]
    monkeypatch.setitem(rule.PRESETS, "tip", replace(tip, exploration=replace(tip.exploration, nullspace=3.0)))
    assert main(["study", "tip", "--resume", str(unfinished), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "the update rule 'tip' now means" in err and "'nullspace_exploration': 3.0" in err and "Traceback" not in err


def test_a_resume_refuses_an_edited_run_json_and_a_checkpoint_of_another_study(unfinished, tmp_path, capsys, monkeypatch):
    """Any edit of run.json breaks its digest, and a checkpoint names the digest of the run.json it
    was saved for (here: one left by another study of the same settings): one line, the directory as it was."""
    from studies import registry
    from studies.cli import main
    from studies.pipeline.setup import StudySpec
    from studies.runner import checkpoint
    from studies.runner.run import run_study

    path = unfinished / ".checkpoint" / "run.json"
    original = path.read_text()
    for key, value in (("seed", 7), ("rule", "paper"), ("runs", "2"), ("chunks", 0)):  # one study, every edit in turn
        record = json.loads(original)
        record[key] = value
        path.write_text(json.dumps(record))
        before = snapshot(unfinished)
        assert main(["study", "tip", "--resume", str(unfinished), "--quiet"]) == 2, key
        err = capsys.readouterr().err
        assert "was edited after the study wrote it" in err and err.count("\n") == 1, key
        assert snapshot(unfinished) == before, key
    path.write_text(original)
    other = tmp_path / "other"
    with monkeypatch.context() as patch:
        patch.setattr(checkpoint, "clear", lambda out: None)
        run_study(registry.get("tip"), StudySpec("tip", runs=2, iterations=4, seed=1), other, rrd=False, figures=False, quiet=True)
    shutil.copy(other / ".checkpoint" / "chunk_0.pkl", unfinished / ".checkpoint" / "chunk_0.pkl")
    before = snapshot(unfinished)
    assert main(["study", "tip", "--resume", str(unfinished), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "belongs to another study than" in err and err.count("\n") == 1 and snapshot(unfinished) == before


def test_a_resume_refuses_after_the_code_changed(unfinished, capsys, monkeypatch):
    from studies.cli import main
    from studies.pipeline import provenance

    monkeypatch.setattr(provenance, "source_fingerprint", lambda: "0" * 64)
    assert main(["study", "tip", "--resume", str(unfinished), "--quiet"]) == 2
    assert "the code of ctxreward changed" in capsys.readouterr().err


def test_resume_without_a_study_is_a_clear_error(tmp_path):
    result = subprocess.run([sys.executable, "-m", "studies.cli", "study", "tip", "--resume", str(tmp_path)],
                            capture_output=True, text=True)
    assert result.returncode == 2 and "nothing to resume" in result.stderr


def test_sweep_on_a_dask_cluster_matches_local_processes(tmp_path):
    from dask.distributed import LocalCluster

    from studies.tools.sweep import grid, run_sweep

    specs = grid("tip", [DEFAULT_SCENE], seeds=[0, 1], runs=[3], iterations=[8])
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        on_cluster = run_sweep(specs, tmp_path / "cluster", scheduler=cluster.scheduler_address, figures=False, quiet=True)
    local = run_sweep(specs, tmp_path / "local", jobs=2, figures=False, quiet=True)
    assert len(on_cluster) == 2 and [r["seed"] for r in on_cluster] == [0, 1]
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]  # noqa: E731
    assert strip(on_cluster) == strip(local)
    table = (tmp_path / "cluster" / "sweep.csv").read_text().splitlines()
    assert len(table) == 3 and table[0].startswith("study,scene,seed")
    assert (tmp_path / "cluster" / "sweep.md").read_text().count("\n") == 4


@pytest.mark.parametrize("answer", [b"HTTP/1.1 400 Bad Request\r\n\r\n", None])
def test_a_server_of_another_kind_at_the_schedulers_address_is_one_line(answer):
    """At --scheduler's port: a server that answers in another protocol (Dask read its bytes as a
    message of exbibytes: a MemoryError), or one that never answers (the client waited for ever)."""
    import socket
    import threading

    from studies.errors import OptionError
    from studies.runner.cluster import connect

    server = socket.create_server(("127.0.0.1", 0))
    kept = []

    def serve():
        connection, _ = server.accept()
        kept.append(connection)  # open, and silent but for the answer
        if answer is not None:
            connection.sendall(answer)

    threading.Thread(target=serve, daemon=True).start()
    address = f"tcp://127.0.0.1:{server.getsockname()[1]}"
    started = time.monotonic()
    with pytest.raises(OptionError, match="cannot reach a Dask scheduler there"):
        connect(address, seconds=1.0)
    assert time.monotonic() - started < 5
    server.close()


def test_sweep_skips_finished_studies(tmp_path, monkeypatch):
    """A finished cell is read back, checked by the provenance its summary holds: no setup is built for it."""
    from studies import registry
    from studies.tools.sweep import grid, run_sweep

    specs = grid("tip", [DEFAULT_SCENE], seeds=[3], runs=[2], iterations=[5])
    first = run_sweep(specs, tmp_path, figures=False, quiet=True)
    summary = tmp_path / first[0]["directory"] / "summary.json"
    stamp = summary.stat().st_mtime_ns

    def unbuilt(spec, scene):
        raise AssertionError("a finished cell's setup was built")

    monkeypatch.setattr(registry.get("tip"), "build_setup", unbuilt)
    again = run_sweep(specs, tmp_path, figures=False, quiet=True)
    assert again == first and summary.stat().st_mtime_ns == stamp
    assert not list(summary.parent.glob("*.png"))  # figures=False


def test_sweep_runs_a_damaged_or_foreign_cell_again_and_marks_a_failing_one(tmp_path, capsys, monkeypatch):
    """A finished cell whose summary.json is damaged, edited, or was made by other code, is run again
    (and the sweep says so); a cell that fails is marked in the table while the other cells still run."""
    from studies.errors import OptionError
    from studies.tools import sweep

    specs = sweep.grid("tip", [DEFAULT_SCENE], seeds=[3], runs=[2], iterations=[5])
    first = sweep.run_sweep(specs, tmp_path, figures=False, quiet=True)
    summary = tmp_path / first[0]["directory"] / "summary.json"
    summary.write_text(summary.read_text()[:100])  # damaged
    again = sweep.run_sweep(specs, tmp_path, figures=False, quiet=True)
    numbers = lambda rows: [{k: v for k, v in row.items() if k != "wall_time_s"} for row in rows]  # noqa: E731
    assert "summary.json is damaged" in capsys.readouterr().out and numbers(again) == numbers(first)
    record = json.loads(summary.read_text())
    for key, value in (("seed", 4), ("return", {**record["return"], "final": [300.0, 300.0]}), ("digest", "0" * 64)):
        summary.write_text(json.dumps({**record, key: value}))  # an edited value, however plausible: the cell is run again
        assert numbers(sweep.run_sweep(specs, tmp_path, figures=False, quiet=True)) == numbers(first)
        assert "was edited after the study wrote it" in capsys.readouterr().out
    other = sweep.run_sweep(sweep.grid("tip", [DEFAULT_SCENE], seeds=[4], runs=[2], iterations=[5]), tmp_path, figures=False, quiet=True)
    shutil.copy(tmp_path / other[0]["directory"] / "summary.json", summary)  # another cell's, whole: not this one's
    assert numbers(sweep.run_sweep(specs, tmp_path, figures=False, quiet=True)) == numbers(first)
    assert "made with other settings than this cell's (the seed)" in capsys.readouterr().out
    copy = tmp_path / "copy" / "scenes" / DEFAULT_SCENE.name  # the same scene and demonstration by other paths: the same cell
    shutil.copytree(DEMO.parent, tmp_path / "copy" / "data")
    copy.parent.mkdir()
    copy.write_bytes(DEFAULT_SCENE.read_bytes())
    with pytest.raises(OptionError, match="the sweep holds the same study twice"):
        sweep.run_sweep(sweep.grid("tip", [DEFAULT_SCENE, copy], seeds=[3], runs=[2], iterations=[5]), tmp_path / "twice", quiet=True)
    from studies.pipeline import provenance

    monkeypatch.setattr(provenance, "source_fingerprint", lambda: "0" * 64)  # as if the code had changed
    sweep.run_sweep(specs, tmp_path, figures=False, quiet=True)
    assert "made with other settings than this cell's (the code of ctxreward)" in capsys.readouterr().out
    monkeypatch.undo()
    broken = tmp_path / "broken.toml"  # its obstacle encloses the demonstration: the study refuses it when it is built
    broken.write_text(DEFAULT_SCENE.read_text().replace("../data/wam_demo.csv", str(DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv"))
                      .replace("center = [0.38, -0.04, 0.45]\nradius = 0.04", "center = [0.30, 0.0, 0.70]\nradius = 0.5"))
    rows = sweep.run_sweep(sweep.grid("tip", [broken, DEFAULT_SCENE], seeds=[3], runs=[2], iterations=[5]), tmp_path / "mixed", figures=False, quiet=True)
    assert "encloses the demonstration" in rows[0]["error"] and rows[1]["error"] == "" and rows[1]["runs_within_limits"] == 2
    assert "encloses the demonstration" in (tmp_path / "mixed" / "sweep.md").read_text()


def test_interrupted_generalization_resumes_every_set(tmp_path):
    out = tmp_path / "generalize"
    command = [sys.executable, "-m", "studies.cli", "study", "generalize", "--out", str(out), "--quiet", "--no-rrd", "--no-figures",
               "--runs", "2", "--iterations", "400"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (out / "set_2" / ".checkpoint" / "chunk_0.pkl").exists():  # set 1 finished, set 2 under way
        assert process.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130 and f"--resume {out}" in stderr
    assert json.loads((out / "set_2" / "summary.json").read_text())["partial"] is True
    resumed = subprocess.run([sys.executable, "-m", "studies.cli", "study", "generalize", "--resume", str(out), "--quiet"],
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    # the reference: set 2 alone, uninterrupted (a set's numbers depend on its via-points and the seed only)
    second = ";".join(",".join(map(str, point)) for point in tomllib.loads(DEFAULT_SCENE.read_text())["generalize"]["viapoint_sets"][1])
    reference = subprocess.run([c if c != str(out) else str(tmp_path / "reference") for c in command] + [f"--viapoints={second}"],
                               capture_output=True, text=True, timeout=300)
    assert reference.returncode == 0, reference.stderr
    a, b = (json.loads((d / "summary.json").read_text()) for d in (out, tmp_path / "reference"))
    assert len(a["sets"]) == 3 and all(s["partial"] is False and s["iterations_done"] == 400 for s in a["sets"])
    assert a["sets"][1]["return"] == b["sets"][0]["return"] and a["sets"][1]["claims"] == b["sets"][0]["claims"]
    assert not list(out.rglob("trials.rrd")) and not list(out.rglob("*.png"))  # as started: set 3, begun after the resume, too


def test_a_generalize_resume_refuses_when_the_scene_changed_between_sets(tmp_path, capsys, monkeypatch):
    """Set 1 finished, the scene edited, then the resume: the sets would come from two scenes."""
    from studies.cli import main
    from studies.runner import checkpoint

    scene = tmp_path / "scene.toml"
    scene.write_text(DEFAULT_SCENE.read_text().replace("../data/wam_demo.csv", str(DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv")))
    out = tmp_path / "generalize"
    with monkeypatch.context() as patch:  # every checkpoint kept: as if interrupted in the last set
        patch.setattr(checkpoint, "clear", lambda out: None)
        assert main(["study", "generalize", "--scene", str(scene), "--runs", "1", "--iterations", "2", "--no-rrd", "--quiet",
                     "--out", str(out)]) == 0
    assert (out / "returns.png").stat().st_size > 0 and "[returns of every set on one scale](returns.png)" in (out / "report.md").read_text()
    for finished in ("set_1", "set_2"):
        checkpoint.clear(out / finished)
    summary = out / "set_1" / "summary.json"
    kept = summary.read_text()
    for damage in (json.dumps({**json.loads(kept), "seed": 9}), kept[:50]):  # a finished set's summary edited, or cut short
        summary.write_text(damage)
        assert main(["study", "generalize", "--resume", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert ("was edited after the study wrote it" in err or "is damaged (JSONDecodeError" in err) and err.count("\n") == 1
    shutil.copy(out / "set_2" / "summary.json", summary)  # another set's, whole (its digest holds): not this set's
    assert main(["study", "generalize", "--resume", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"the finished part {out / 'set_1'} differs from what the study would make now in the study's own settings" in err and err.count("\n") == 1
    summary.write_text(kept)
    scene.write_text(scene.read_text().replace("radius = 0.04", "radius = 0.041"))
    before = sorted((p.relative_to(out), p.stat().st_mtime_ns) for p in out.rglob("*") if p.name != ".ctxreward.lock")
    assert main(["study", "generalize", "--resume", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"the finished part {out / 'set_1'} differs from what the study would make now in the scene file" in err and err.count("\n") == 1
    assert sorted((p.relative_to(out), p.stat().st_mtime_ns) for p in out.rglob("*") if p.name != ".ctxreward.lock") == before


def test_a_resume_refuses_a_recording_with_a_block_of_trials_missing(tmp_path, capsys, monkeypatch):
    """The checkpoint's blocks of recorded trials must cover every iteration it saved, each whole and
    its own: else the resumed recording would lack a block of trials, or hold the wrong ones."""
    from studies import registry
    from studies.cli import main
    from studies.pipeline.setup import StudySpec
    from studies.runner import checkpoint
    from studies.runner.run import run_study

    iterations = CHECKPOINT_EVERY + 3  # two blocks: [0, 25) and [25, 28)
    out = tmp_path / "unfinished"
    with monkeypatch.context() as patch:
        patch.setattr(checkpoint, "clear", lambda out: None)
        run_study(registry.get("tip"), StudySpec("tip", runs=1, iterations=iterations, seed=1), out, figures=False, quiet=True)
    blocks = sorted((out / ".checkpoint").glob("chunk_0.trials_*.npy"))
    assert [b.name for b in blocks] == ["chunk_0.trials_000000.npy", f"chunk_0.trials_{CHECKPOINT_EVERY:06d}.npy"]
    kept = tmp_path / "kept"
    shutil.copytree(out / ".checkpoint", kept)
    for missing, gap in zip(blocks, ((0, CHECKPOINT_EVERY - 1), (CHECKPOINT_EVERY, iterations - 1))):
        missing.unlink()
        before = snapshot(out)
        assert main(["study", "tip", "--resume", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert f"the recorded trials of iterations {gap[0]}..{gap[1]} are missing" in err and err.count("\n") == 1
        assert snapshot(out) == before
        shutil.copy(kept / missing.name, missing)
    for damage, message in ((lambda: blocks[1].write_bytes(blocks[1].read_bytes()[:1000]), "is damaged (ValueError: cut short"),
                            (lambda: shutil.copy(blocks[0], blocks[1]), "are not those of this study's chunk 0 from iteration 25")):
        damage()  # truncated, or another block copied over it: a recording of the wrong trials
        before = snapshot(out)
        assert main(["study", "tip", "--resume", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1 and snapshot(out) == before
        shutil.copy(kept / blocks[1].name, blocks[1])
    assert main(["study", "tip", "--resume", str(out), "--quiet"]) == 0  # whole again: it resumes
    assert sum(count_trials(out / "trials.rrd").values()) == iterations


def small(out, *options):
    from studies.cli import main

    return main(["study", "tip", "--runs", "2", "--iterations", "3", "--no-rrd", "--no-figures", "--quiet", "--out", str(out), *options])


def test_a_second_writer_is_refused_naming_the_holder(tmp_path, capsys):
    from studies.runner.outdir import OutputDirectory

    with OutputDirectory(tmp_path / "busy"):
        assert small(tmp_path / "busy") == 2
    assert f"process {os.getpid()}" in capsys.readouterr().err
    assert small(tmp_path / "busy") == 0  # the lock went with its holder


def test_a_directory_holding_a_study_is_refused_unless_overwritten(tmp_path, capsys):
    out = tmp_path / "study"
    assert small(out) == 0
    first = json.loads((out / "summary.json").read_text())
    assert small(out, "--seed", "1") == 2
    assert "holds a finished study" in capsys.readouterr().err
    assert json.loads((out / "summary.json").read_text()) == first  # untouched
    (out / "stray.txt").write_text("left over")
    assert small(out, "--seed", "1", "--overwrite") == 0
    assert not (out / "stray.txt").exists() and json.loads((out / "summary.json").read_text())["seed"] == 1


def test_overwrite_never_clears_a_directory_ctxreward_did_not_make(tmp_path, capsys, monkeypatch):
    """An empty --out (an unset variable) is an error, not the current directory; a directory that
    holds files of someone else's is refused even with --overwrite, and keeps them."""
    from studies.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "thesis.tex").write_text("years of work")
    for command in (["study", "tip", "--overwrite"], ["compare"], ["probe"], ["sweep"]):
        with pytest.raises(SystemExit) as exit:
            main([*command, "--out", "", "--quiet"] if command[0] != "probe" else [*command, "--out", ""])
        assert exit.value.code == 2 and "got an empty path" in capsys.readouterr().err
    for out in (tmp_path, tmp_path / "data"):
        (out / "data").mkdir(exist_ok=True)
        (out / "notes.txt").write_text("mine")
        assert small(out, "--overwrite") == 2
        assert "was not made by ctxreward" in capsys.readouterr().err
        assert (out / "notes.txt").read_text() == "mine" and (tmp_path / "thesis.tex").exists()
        assert not (out / ".ctxreward.lock").exists()  # refused: the directory as it was, no lock file left
    (tmp_path / "data" / ".lock").write_text("a user's own lock file")  # not ctxreward's name
    assert small(tmp_path / "data") == 2 and (tmp_path / "data" / ".lock").read_text() == "a user's own lock file"
    assert small(tmp_path / "a" / "b" / "c", "--reward-components", "40") == 2  # refused: the parents it made go too
    assert "K^r = 40" in capsys.readouterr().err and not (tmp_path / "a").exists()
    assert small(tmp_path / "fresh") == 0 and small(tmp_path / "fresh", "--overwrite") == 0  # made by ctxreward: cleared, run again
    for option, name in (("--scene", "my.toml"), ("--demo", "demo.csv"), ("--urdf", "arm.urdf")):  # an input inside: not cleared
        source = {"--scene": DEFAULT_SCENE, "--demo": DEMO, "--urdf": URDF_PATH}[option]
        (tmp_path / "fresh" / name).write_bytes(source.read_bytes())
        assert small(tmp_path / "fresh", option, str(tmp_path / "fresh" / name), "--overwrite") == 2
        assert f"{tmp_path / 'fresh' / name} is an input of this study and lies inside" in capsys.readouterr().err
        assert (tmp_path / "fresh" / name).read_bytes() == source.read_bytes() and (tmp_path / "fresh" / "summary.json").is_file()
        (tmp_path / "fresh" / name).unlink()
    (tmp_path / "fresh" / ".ctxreward").unlink()  # a study written before the marker existed: its summary names ctxreward
    assert small(tmp_path / "fresh", "--overwrite") == 0 and (tmp_path / "fresh" / ".ctxreward").is_file()


def test_an_interrupted_study_is_kept_and_a_damaged_checkpoint_is_a_clear_error(tmp_path, capsys):
    out = tmp_path / "interrupted"
    process = start_study(out, "--no-rrd", "--no-figures")
    wait_for_checkpoint(out, process, 1)
    process.send_signal(signal.SIGINT)
    process.communicate(timeout=60)
    assert small(out) == 2  # a new study does not delete it
    assert f"--resume {out}" in capsys.readouterr().err
    assert (out / ".checkpoint" / "run.json").is_file()
    state = out / ".checkpoint" / "chunk_0.pkl"
    state.write_bytes(state.read_bytes()[:100])
    resumed = subprocess.run([sys.executable, "-m", "studies.cli", "study", "tip", "--resume", str(out), "--quiet"],
                             capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 2 and "is damaged" in resumed.stderr and "Traceback" not in resumed.stderr


def test_sweep_cells_are_keyed_by_what_determines_their_numbers(tmp_path):
    from studies.tools.sweep import grid, run_sweep

    folders = [tmp_path / "a", tmp_path / "b"]
    text = DEFAULT_SCENE.read_text().replace("../data/wam_demo.csv", str(DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv"))
    for folder, y in zip(folders, ("-0.05", "-0.07")):  # via-point 2 moved in b
        folder.mkdir()
        (folder / "my.toml").write_text(text.replace("[0.38, -0.05, 0.72],", f"[0.38, {y}, 0.72],", 1))
    rows = run_sweep(grid("tip", [f / "my.toml" for f in folders], [0], [2], [3]), tmp_path / "sweep", figures=False, quiet=True)
    assert rows[0]["directory"] != rows[1]["directory"] and rows[0]["return_initial"] != rows[1]["return_initial"]
    (folders[0] / "my.toml").write_text(text.replace("[0.38, -0.05, 0.72],", "[0.38, -0.07, 0.72],", 1))  # edited: as b
    again = run_sweep(grid("tip", [folders[0] / "my.toml"], [0], [2], [3]), tmp_path / "sweep", figures=False, quiet=True)
    assert again[0]["directory"] != rows[0]["directory"] and again[0]["return_final_mean"] == rows[1]["return_final_mean"]
    long = tmp_path / ("a_scene_named_at_length_" * 10 + ".toml")  # 245 characters: its cell's name must still fit
    long.write_text(text)
    rows = run_sweep(grid("tip", [long], [0], [1], [2]), tmp_path / "sweep", figures=False, quiet=True)
    assert rows[0]["error"] == "" and len(rows[0]["directory"]) < 100


def test_a_checkpoint_removal_cut_short_gives_one_consistent_advice(tmp_path, capsys):
    """kill -9 while a finished study removes its checkpoint leaves .checkpoint without run.json
    (run.json goes first): neither a new study nor a resume may advise the other."""
    from studies.cli import main

    out = tmp_path / "finished"
    assert main(["study", "tip", "--runs", "1", "--iterations", "2", "--no-rrd", "--no-figures", "--quiet", "--out", str(out)]) == 0
    (out / ".checkpoint").mkdir()
    (out / ".checkpoint" / "chunk_0.pkl").write_bytes(b"left over")
    capsys.readouterr()
    assert main(["study", "tip", "--runs", "1", "--iterations", "2", "--no-rrd", "--no-figures", "--quiet", "--out", str(out)]) == 2
    new = capsys.readouterr().err
    assert "a finished study" in new and "--resume" not in new and "--overwrite" in new
    assert main(["study", "tip", "--resume", str(out), "--quiet"]) == 2
    resumed = capsys.readouterr().err
    assert "nothing to resume" in resumed and "interrupted" not in resumed


def test_a_resume_refuses_after_the_urdf_changed(tmp_path, capsys, monkeypatch):
    """The --urdf file is hashed into run.json: a changed link offset is not used on resume."""
    from kinematics.wam_urdf import URDF_PATH
    from studies import registry
    from studies.cli import main
    from studies.pipeline.setup import StudySpec
    from studies.runner import checkpoint
    from studies.runner.run import run_study

    urdf = tmp_path / "wam.urdf"
    urdf.write_text(URDF_PATH.read_text())
    out = tmp_path / "unfinished"
    with monkeypatch.context() as patch:
        patch.setattr(checkpoint, "clear", lambda out: None)
        run_study(registry.get("tip"), StudySpec("tip", runs=1, iterations=2, seed=1, urdf=urdf), out, rrd=False, figures=False, quiet=True)
    urdf.write_text(URDF_PATH.read_text() + "\n<!-- an edit -->\n")
    assert main(["study", "tip", "--resume", str(out), "--quiet"]) == 2
    assert "the URDF file changed" in capsys.readouterr().err


def test_a_resume_writes_the_outputs_its_study_started_with(tmp_path, capsys, monkeypatch):
    """Started with --no-rrd --no-figures, resumed without them: still no recording and no figure,
    and the report says so (a recording would lack the trials before the resume)."""
    from studies.cli import main
    from studies.runner import checkpoint

    out = tmp_path / "unfinished"
    with monkeypatch.context() as patch:
        patch.setattr(checkpoint, "clear", lambda out: None)
        assert main(["study", "tip", "--runs", "1", "--iterations", "2", "--no-rrd", "--no-figures", "--quiet", "--out", str(out)]) == 0
    assert main(["study", "tip", "--resume", str(out), "--quiet"]) == 0
    assert not (out / "trials.rrd").exists() and not list(out.glob("*.png"))
    report = (out / "report.md").read_text()
    assert "No figures (--no-figures); no recording of the trials (--no-rrd)." in report and "](motion.png)" not in report
    assert not (out / ".checkpoint").exists()


def test_a_study_interrupted_before_its_first_iteration_writes_every_output_and_resumes(tmp_path, capsys, monkeypatch):
    """Ctrl-C as the refinement starts: a partial study of 0 iterations, every output written
    (returns.png with the references only), and a resume runs all of it."""
    from studies.cli import main
    from studies.runner import chunks as runner

    class InterruptedAtOnce(runner.Refinement):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            signal.raise_signal(signal.SIGINT)  # to the study's own handler: stop before the first iteration

    out = tmp_path / "early"
    with monkeypatch.context() as patch:
        patch.setattr(runner, "Refinement", InterruptedAtOnce)
        assert main(["study", "tip", "--runs", "2", "--iterations", "4", "--quiet", "--out", str(out)]) == 130
    assert f"continue with --resume {out}" in capsys.readouterr().err
    partial = json.loads((out / "summary.json").read_text())
    assert partial["partial"] is True and partial["iterations_done"] == 0 and partial["return"]["curve_mean"] == []
    assert all((out / name).stat().st_size > 0 for name in ("returns.png", "rewards.png", "motion.png", "policy.png", "report.md"))
    assert sum(count_trials(out / "trials.rrd").values()) == 0
    assert main(["study", "tip", "--resume", str(out), "--quiet"]) == 0
    assert json.loads((out / "summary.json").read_text())["iterations_done"] == 4


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_swallowed_while_the_study_is_built_still_stops_it(tmp_path, capsys, monkeypatch, sig):
    """CasADi converts its arguments with Python code and takes any exception there for a type that
    does not match: a signal that came then was lost (the study ran to its end, exit 0)."""
    from studies import registry
    from studies.cli import main

    tip = registry.get("tip")
    build = tip.build_setup

    def swallowing(spec, scene):
        try:
            os.kill(os.getpid(), sig)
            time.sleep(5)  # not reached: the handler raises at once
        except BaseException:  # as CasADi's conversion does
            pass
        return build(spec, scene)

    monkeypatch.setattr(tip, "build_setup", swallowing)
    out = tmp_path / "new"
    assert main(["study", "tip", "--runs", "1", "--iterations", "3", "--quiet", "--no-rrd", "--out", str(out)]) == 128 + sig
    assert capsys.readouterr().err == f"ctxreward: interrupted while the study was being set up; continue with --resume {out}\n"
    monkeypatch.undo()
    assert main(["study", "tip", "--resume", str(out), "--quiet"]) == 0  # and it does
    assert json.loads((out / "summary.json").read_text())["iterations_done"] == 3


def test_a_study_started_with_ctrl_c_ignored_keeps_ignoring_it(tmp_path):
    """A shell starts a background job (``ctxreward … &`` in a script) with SIGINT ignored, so that a
    Ctrl-C at the terminal does not stop it: the refinement keeps it so."""
    out = tmp_path / "background"
    process = subprocess.Popen(
        [sys.executable, "-m", "studies.cli", "study", "tip", "--out", str(out), "--quiet", "--runs", "2",
         "--iterations", str(ITERATIONS), "--no-rrd", "--no-figures"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    wait_for_checkpoint(out, process, 1)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 0, stderr
    assert json.loads((out / "summary.json").read_text())["iterations_done"] == ITERATIONS


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_a_study_is_built_is_one_line_and_keeps_nothing(tmp_path, capsys, monkeypatch, sig):
    from studies import registry
    from studies.cli import main

    def interrupted(spec, scene):
        os.kill(os.getpid(), sig)  # (SIGINT: Python's KeyboardInterrupt; SIGTERM: the command's handler)
        time.sleep(5)  # not reached: the handler raises at once

    monkeypatch.setattr(registry.get("tip"), "build_setup", interrupted)
    out, handler = tmp_path / "new", signal.getsignal(signal.SIGTERM)
    assert main(["study", "tip", "--runs", "1", "--iterations", "1", "--quiet", "--out", str(out)]) == 128 + sig
    err = capsys.readouterr().err
    assert err == "ctxreward: interrupted while the study was being set up; nothing was kept: run it again\n"
    assert not out.exists() and signal.getsignal(signal.SIGTERM) == handler  # the command's handler is gone again


def test_sweep_runs_again_a_cell_replaced_by_a_study_of_another_rule(tmp_path, capsys):
    """A finished cell overwritten by `study tip --rule paper` with the same seed, runs and iterations
    is not read back as the cell: it was made with another rule."""
    from studies.cli import main
    from studies.tools import sweep

    specs = sweep.grid("tip", [DEFAULT_SCENE], seeds=[3], runs=[2], iterations=[5])
    first = sweep.run_sweep(specs, tmp_path, figures=False, quiet=True)
    cell = tmp_path / first[0]["directory"]
    assert main(["study", "tip", "--rule", "paper", "--seed", "3", "--runs", "2", "--iterations", "5", "--no-rrd",
                 "--no-figures", "--quiet", "--overwrite", "--out", str(cell)]) == 0
    replaced = json.loads((cell / "summary.json").read_text())["return"]["final"]
    capsys.readouterr()
    again = sweep.run_sweep(specs, tmp_path, figures=False, quiet=True)
    assert "made with other settings than this cell's (the update rule's settings)" in capsys.readouterr().out
    assert again[0]["return_final_mean"] == first[0]["return_final_mean"] != round(sum(replaced) / 2, 4)


def _limited(resource_name, value):
    import resource

    def apply():
        limit = getattr(resource, resource_name)
        resource.setrlimit(limit, (value, resource.getrlimit(limit)[1]))
    return apply


@pytest.mark.parametrize("limit, options, message", [
    (("RLIMIT_NOFILE", 16), ["--jobs", "2", "--no-rrd"], "too many open files (this process may open 16: ulimit -n)"),
    (("RLIMIT_FSIZE", 100_000), [], "File too large while writing"),
    (("RLIMIT_FSIZE", 200_000), ["--no-figures"], "File too large while writing"),  # the recording (~0.6 MB), as rerun's writer streams it
])
def test_a_limit_of_the_machine_is_one_line_and_the_study_resumes(tmp_path, limit, options, message):
    out = tmp_path / "out"
    command = [sys.executable, "-m", "studies.cli", "study", "tip", "--runs", "2", "--iterations", "3", "--quiet",
               "--out", str(out), *options]
    limited = subprocess.run(command, capture_output=True, text=True, timeout=300, preexec_fn=_limited(*limit))
    assert limited.returncode == 2 and limited.stderr.count("\n") == 1 and message in limited.stderr, limited.stderr
    assert f"then --resume {out}" in limited.stderr
    assert not list(out.glob(".trials.rrd.*")) and not (out / "trials.rrd").exists()  # nothing cut short, under any name
    resumed = subprocess.run([sys.executable, "-m", "studies.cli", "study", "tip", "--resume", str(out), "--quiet"],
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads((out / "summary.json").read_text())["partial"] is False


def test_a_deleted_current_directory_and_a_non_utf8_out_are_one_line_or_work(tmp_path):
    gone = tmp_path / "gone"
    gone.mkdir()
    script = f"import os, sys; os.chdir({str(gone)!r}); os.rmdir({str(gone)!r}); from studies.cli import main; sys.exit(main(sys.argv[1:]))"
    result = subprocess.run([sys.executable, "-c", script, "study", "tip", "--jobs", "2", "--out", str(tmp_path / "x")],
                            capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})
    assert result.returncode == 2 and result.stderr == ("ctxreward: error: the current directory no longer exists (deleted "
                                                        "since the shell entered it); cd into an existing directory\n")
    assert not (tmp_path / "x").exists()
    odd = os.fsencode(tmp_path) + b"/out\xff"  # a valid POSIX name that is not UTF-8
    result = subprocess.run([os.fsencode(sys.executable), b"-m", b"studies.cli", b"study", b"tip", b"--runs", b"1", b"--iterations",
                             b"2", b"--no-rrd", b"--no-figures", b"--quiet", b"--out", odd], capture_output=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert os.path.isfile(odd + b"/summary.json")


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_scheduler(port: int) -> subprocess.Popen:
    """A Dask scheduler as a user starts one, in a process of its own; waits until it answers."""
    import socket

    scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--port", str(port),
                                  "--dashboard-address", ":0"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for _ in range(300):
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return scheduler
        time.sleep(0.1)
    scheduler.kill()
    raise RuntimeError("the scheduler did not start")


def test_a_scheduler_without_workers_or_lost_mid_sweep_is_one_line(tmp_path):
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    command = [sys.executable, "-m", "studies.cli", "sweep", "--study", "tip", "--runs", "2", "--no-figures", "--quiet",
               "--scheduler", address, "--out", str(tmp_path / "sweep")]
    scheduler = _start_scheduler(port)
    worker = None
    try:
        started = time.monotonic()
        alone = subprocess.run([*command, "--seeds", "0", "--iterations", "3"], capture_output=True, text=True, timeout=120)
        assert alone.returncode == 2 and alone.stderr.count("\n") == 1 and "has no workers" in alone.stderr, alone.stderr
        assert time.monotonic() - started < 40
        worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                                   "--nworkers", "1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})
        sweep = subprocess.Popen([*command, "--seeds", "0-7", "--iterations", "1500"], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        for _ in range(600):  # a cell is running on the worker: then the scheduler goes
            if list((tmp_path / "sweep").glob("tip_*/.checkpoint")):
                break
            time.sleep(0.1)
        scheduler.kill()
        _, stderr = sweep.communicate(timeout=300)
        if sweep.returncode == 0:  # the client got every row back before it saw the scheduler gone: a whole table, no noise
            assert stderr == "" and len((tmp_path / "sweep" / "sweep.csv").read_text().splitlines()) == 9
        else:
            assert sweep.returncode == 2 and stderr.count("\n") == 1, stderr
            assert "went away during the sweep" in stderr and "run the same command again" in stderr
    finally:
        for process in (worker, scheduler):
            if process is not None:
                process.kill()
                process.wait()
