"""A study of many runs in bounded memory: its trials held a block at a time and read back from disk,
its runs in chunks advanced in lockstep, with the numbers and the recording of one chunk."""

from types import SimpleNamespace

import numpy as np
import pytest
from rerun.chunk import RrdReader

from studies import registry
from studies.outputs import trial_log
from studies.outputs.trial_log import TrialBlocks, TrialLayout, TrialLog, read_block, write_block
from studies.pipeline.setup import StudySpec
from studies.runner import chunks
from studies.runner.run import run_study


def _trials(rng, runs: int, steps: int, candidates: int) -> SimpleNamespace:
    return SimpleNamespace(tracked=rng.normal(size=(runs, steps, 3)), rewards=rng.uniform(size=(runs, steps, candidates)),
                           returns=rng.normal(size=runs))


def test_trial_blocks_give_back_every_trial_of_every_run_in_order(tmp_path, monkeypatch):
    """Two chunks' logs (3 and 2 runs), blocks of at most 3 iterations, read back one run at a time:
    every field of every trial as logged (decimated as the layout says), up to the iterations asked for."""
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 2.0, 200)
    layout = TrialLayout(t, body_points=13, candidates=4, snapshots=6)
    iterations, expected, parts = 7, [], []
    for chunk, runs in enumerate((np.arange(3), np.arange(3, 5))):
        log, blocks = TrialLog(runs, layout, capacity=3), []
        for iteration in range(iterations):
            trials, body = _trials(rng, len(runs), len(t), 4), rng.normal(size=(len(runs), 6, 13, 3))
            log.add(iteration, trials, body)
            expected.append((runs, iteration, trials, body))
            if log.full or iteration == iterations - 1:
                start, records = log.take()
                path = tmp_path / f"chunk_{chunk}.trials_{start:06d}.npy"
                write_block(path, f"stamp {chunk} {start}", records)
                assert read_block(path)[0] == f"stamp {chunk} {start}"
                blocks.append((start, path))
        assert [start for start, _ in blocks] == [0, 3, 6]
        parts.append((runs, blocks))
    monkeypatch.setattr(trial_log, "READ_BYTES", 1)  # one run at a time
    for filled in (iterations, 5):
        recorded = TrialBlocks(layout, parts, filled)
        groups = list(recorded.groups())
        assert [list(runs) for runs, _ in groups] == [[0], [1], [2], [3], [4]]
        records = np.concatenate([r for _, r in groups])
        assert records.shape == (5, filled)
        for runs, iteration, trials, body in expected:
            if iteration < filled:
                got = records[runs, iteration]
                np.testing.assert_array_equal(got["tracked"], trials.tracked[:, layout.tracked_steps].astype(np.float32))
                np.testing.assert_array_equal(got["body"], body.astype(np.float32))
                np.testing.assert_array_equal(got["rewards"], trials.rewards[:, layout.reward_steps].transpose(0, 2, 1).astype(np.float32))
                np.testing.assert_array_equal(got["returns"], trials.returns)
        np.testing.assert_array_equal(recorded.run(4), records[4])
    path = parts[0][1][1][1]
    path.write_bytes(path.read_bytes()[:-1])  # cut short by a byte
    with pytest.raises(ValueError, match="cut short"):
        read_block(path)
    with pytest.raises(ValueError, match="iterations in order"):
        TrialLog(np.arange(2), layout, 3).add(1, _trials(rng, 2, len(t), 4), np.zeros((2, 6, 13, 3)))


def _recorded_returns(path) -> dict[str, list]:
    rows: dict[str, list] = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.startswith("/runs/") and chunk.entity_path.endswith("/return") and chunk.timeline_names:
            table = chunk.to_record_batch().to_pydict()
            column = next(k for k in table if k.endswith("scalars"))
            rows.setdefault(chunk.entity_path, []).extend(zip(table["iteration"], np.ravel(table[column]), strict=True))
    return {entity: [value for _, value in sorted(values)] for entity, values in rows.items()}


@pytest.mark.slow
def test_a_study_in_several_chunks_in_one_process_has_the_numbers_and_the_recording_of_one(tmp_path, monkeypatch):
    spec = StudySpec("tip", runs=5, iterations=30, seed=6)
    one = run_study(registry.get("tip"), spec, tmp_path / "one", figures=False, quiet=True)
    monkeypatch.setattr(chunks, "RUNS_PER_CHUNK", 2)  # three chunks, in lockstep
    monkeypatch.setattr(chunks, "LOG_BYTES", 1)  # a block of trials written at every iteration
    monkeypatch.setattr(trial_log, "READ_BYTES", 1)  # and read back one run at a time
    several = run_study(registry.get("tip"), spec, tmp_path / "several", figures=False, quiet=True)
    assert several.returns == one.returns and several.viapoint_distance == one.viapoint_distance
    with np.load(tmp_path / "one" / "results.npz") as a, np.load(tmp_path / "several" / "results.npz") as b:
        for name in a:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    recorded = _recorded_returns(tmp_path / "several" / "trials.rrd")
    assert recorded == _recorded_returns(tmp_path / "one" / "trials.rrd")
    assert sorted(recorded) == [f"/runs/{b:02d}/return" for b in range(5)]
    curve = np.load(tmp_path / "several" / "results.npz")["curve"]
    for b in range(5):
        np.testing.assert_array_equal(recorded[f"/runs/{b:02d}/return"], curve[b])
