"""The shape of the code: imports go one way down, studies come from one registry, and the results
schema round-trips."""

import ast
import json
from pathlib import Path

import numpy as np
import pytest

from kinematics.least_squares import DampedLeastSquares
from studies import registry
from studies.outputs.schema import EditedSummary, GeneralizeSummary, Summary, read_summary

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ["kinematics", "policy", "nullspace", "studies"]  # each may import only those before it
# inside studies, in the same way: SIGTERM as Ctrl-C, the input errors, the machine's limits, the inputs and the method, the outputs, the study
# base, the run lifecycle, the studies themselves, the registry that finds them, the tools, the command
# line and its entry point (which imports the command line once it handles signals)
STUDY_LAYERS = ["signals", "errors", "resources", "pipeline", "outputs", "study", "runner", "builtin", "examples", "registry", "tools", "cli",
                "entry"]


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Every project module → the project modules it imports, at any level of the file."""
    modules = {module_name(p): p for layer in LAYERS for p in (ROOT / layer).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
            else:
                continue
            targets |= {f for f in found if f in modules and f != name}
        graph[name] = targets
    return graph


def rank(module: str) -> tuple[int, int]:
    """A module's layer, and inside studies its folder's (the package ``studies`` itself ranks lowest)."""
    parts = module.split(".")
    inner = STUDY_LAYERS.index(parts[1]) + 1 if parts[0] == "studies" and len(parts) > 1 else 0
    return LAYERS.index(parts[0]), inner


def upward_imports(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    return sorted((m, t) for m, targets in graph.items() for t in targets if rank(t) > rank(m))


def test_every_studies_folder_has_a_layer():
    folders = {p.parent.name for p in (ROOT / "studies").glob("*/__init__.py")} | {p.stem for p in (ROOT / "studies").glob("*.py")}
    assert folders - {"__init__"} == set(STUDY_LAYERS)


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}

    def visit(node: str, path: list[str]) -> list[str] | None:
        state[node] = 1
        for target in sorted(graph.get(node, ())):
            if state.get(target) == 1:
                return path[path.index(target):] + [target]
            if target not in state and (cycle := visit(target, path + [target])):
                return cycle
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node, [node])):
            return cycle
    return None


def test_no_import_points_up_a_layer():
    assert upward_imports(import_graph()) == []


def test_import_graph_has_no_cycle():
    assert find_cycle(import_graph()) is None


def test_the_checks_catch_a_cycle_and_an_upward_arrow():
    graph = import_graph()
    assert "studies.pipeline.setup" in graph["studies.runner.run"] and "kinematics.target" in graph["nullspace.tasks"]
    assert find_cycle({"studies.a": {"studies.b"}, "studies.b": {"studies.c"}, "studies.c": {"studies.a"}}) == [
        "studies.a", "studies.b", "studies.c", "studies.a"]
    assert upward_imports({"nullspace.x": {"studies.runner.run"}, "studies.runner.run": {"policy"}}) == [("nullspace.x", "studies.runner.run")]


def test_registry_finds_the_built_in_studies_and_the_example():
    assert registry.names()[:3] == ["tip", "generalize", "midpoint"]
    assert "vertical_line" in registry.names()
    sections = registry.scene_sections()
    assert {"refinement", "generalize", "midpoint", "vertical_line"} <= set(sections)


@pytest.mark.slow
def test_a_new_study_runs_from_its_one_module(tmp_path):
    """``studies/examples/vertical_line.py`` is picked up by the CLI; its lock holds."""
    from kinematics import ContinuumRobot
    from studies.cli import main

    scene = ROOT / "studies" / "scenes" / "four_modules.toml"
    assert main(["study", "vertical_line", "--scene", str(scene), "--runs", "2", "--iterations", "4",
                 "--out", str(tmp_path), "--no-rrd", "--no-figures", "--quiet"]) == 0
    s = read_summary(tmp_path / "summary.json")
    assert s.study == "vertical_line" and s.study_fields["locked_task"] == "tip_on_vertical_line"
    assert s.tip_drift["position_m"] <= 1e-6
    assert "largest drift of the locked task (tip_on_vertical_line)" in (tmp_path / "report.md").read_text()
    q = np.load(tmp_path / "results.npz")["final_q"].reshape(-1, 12)
    tip = ContinuumRobot(4, 0.075, 0.012).tip_position(q)
    np.testing.assert_allclose(tip[:, :2], 0.0, atol=1e-6)


def test_a_scene_without_the_study_section_is_a_clear_error(tmp_path, capsys):
    from studies.cli import main

    scene = ROOT / "studies" / "scenes" / "paper.toml"
    assert main(["study", "vertical_line", "--scene", str(scene), "--out", str(tmp_path), "--quiet"]) == 2
    assert "has no [vertical_line] section" in capsys.readouterr().err


def test_summary_round_trips_through_json(tmp_path):
    record = {
        "study": "midpoint", "seed": 1, "runs": 2, "iterations": 3, "scene": "s.toml", "demo": "d.csv",
        "hashes": {"scene_sha256": "a", "demo_sha256": "b"}, "versions": {"ctxreward": "0"}, "wall_time_s": 1.5,
        "partial": False, "candidates": ["viapoint_2", "obstacle"], "viapoints": [[0.0, 0.1, 0.2]], "scale": 0.2,
        "tracked_point": 1.5, "reward_profile_max": [0.4, 1.0], "reward_components": 5, "reward_context": "time",
        "return": {"demo": 1.0, "initial": [2.0, 2.0], "final": [3.0, 4.0], "curve_mean": [1, 2, 3], "curve_std": [0, 0, 0]},
        "viapoint_distance": {"names": ["viapoint_2"], "demo": [0.03], "initial": [[0.02], [0.02]], "final": [[0.01], [0.01]]},
        "contact_free": {"demo": True, "initial": [False, False], "final": [True, True]},
        "claims": {"relevant_viapoints": ["viapoint_2"], "irrelevant_profile_max": 0.0, "initial_contact_steps": 4,
                   "runs_improved": 2, "runs_closer_than_demo": 2, "runs_closer_than_initial": 2, "runs_contact_free": 2,
                   "runs_within_limits": 1},
        "iterations_done": 3,
        "module_stretch": {"limits": [0.25, 2.5], "initial": [[0.9, 1.2], [0.9, 1.2]], "final": [[0.3, 1.4], [0.2, 1.1]],
                           "final_within_limits": [True, False]},
        "update_rule": {"name": "paper"},
        "timings_s": {"setup": 0.5, "refinement": 0.75, "outputs": 0.25}, "tip_drift": {"position_m": 1e-9},
        "tip_drift_per_run": {"position_m": [1e-9, 1e-10]}, "schema_version": 1, "locked_task": "tip_pose",
    }
    summary = Summary.from_json(record)
    assert summary.returns.final == [3.0, 4.0] and summary.study_fields == {"locked_task": "tip_pose"}
    assert summary.to_json() == record
    path = tmp_path / "summary.json"
    path.write_text(GeneralizeSummary([summary, summary]).write_text())
    back = read_summary(path)
    assert isinstance(back, GeneralizeSummary) and back.sets[1].to_json() == record
    edited = json.loads(path.read_text())
    edited["sets"][0]["seed"] = 2
    path.write_text(json.dumps(edited))  # an edit, a key dropped: neither reads as what the study wrote
    with pytest.raises(EditedSummary, match="was edited after the study wrote it"):
        read_summary(path)
    path.write_text(json.dumps({k: v for k, v in json.loads(GeneralizeSummary([summary]).write_text()).items() if k != "digest"}))
    with pytest.raises(EditedSummary):
        read_summary(path)
    older = {k: v for k, v in record.items() if k != "module_stretch"}  # a summary written before the limits were recorded
    older["claims"] = {k: v for k, v in record["claims"].items() if k != "runs_within_limits"}
    assert Summary.from_json(older).module_stretch is None and Summary.from_json(older).claims.runs_within_limits is None
    summary.study_fields["claims"] = 1
    with pytest.raises(ValueError, match="overwrite"):
        summary.to_json()


def test_damped_least_squares_against_the_closed_form():
    """One step of the solver is Jᵀ(JJᵀ + λI)⁻¹e; on a linear residual it converges to the
    minimum-norm solution, and a nullspace motion moves along the nullspace only."""
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(2, 4)), rng.normal(size=2)
    solver = DampedLeastSquares(damping=1e-3, iterations=1)
    step = solver.step(np.zeros(4), b, A)
    np.testing.assert_allclose(step, A.T @ np.linalg.solve(A @ A.T + 1e-3 * np.eye(2), b), rtol=1e-12)
    exact = DampedLeastSquares(damping=0.0, iterations=50, tolerance=1e-12)
    q, converged = exact.solve(lambda q: (b - A @ q, A), np.zeros(4))
    assert converged
    np.testing.assert_allclose(q, np.linalg.pinv(A) @ b, atol=1e-10)
    pull = rng.normal(size=4)
    q2, _ = exact.solve(lambda q: (b - A @ q, A), np.zeros(4), nullspace=lambda q, J, J_pinv, first: (np.eye(4) - J_pinv @ J) @ (pull - q))
    np.testing.assert_allclose(A @ q2, b, atol=1e-10)
    np.testing.assert_allclose(q2 - np.linalg.pinv(A) @ b, (np.eye(4) - np.linalg.pinv(A) @ A) @ pull, atol=1e-8)
    bounded = DampedLeastSquares(damping=0.0, iterations=5, lower=np.full(4, -0.01), upper=np.full(4, 0.01))
    assert np.all(np.abs(bounded.solve(lambda q: (b - A @ q, A), np.zeros(4))[0]) <= 0.01)


@pytest.mark.slow
def test_a_scene_names_a_lock_of_ones_own_and_a_resume_imports_it_again(tmp_path, monkeypatch):
    """``lock = "module:factory"`` in [midpoint]: the study holds that task, run.json records the
    name, and ``--resume`` in a new process finds it where Python can import it (and says how to
    make it importable where it cannot)."""
    import subprocess
    import sys

    from studies.runner import checkpoint

    (tmp_path / "my_tasks.py").write_text(
        "import numpy as np\nfrom studies.examples.vertical_line import TipOnVerticalLine\n\n"
        "def line_lock(robot, position, angles):\n    return TipOnVerticalLine(robot, np.asarray(position)[:2])\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    source = ROOT / "studies" / "scenes" / "four_modules.toml"
    scene = tmp_path / "scene.toml"
    scene.write_text(source.read_text().replace('lock = "tip_position"', 'lock = "my_tasks:line_lock"')
                     .replace("../data/", f"{source.parent.parent / 'data'}/"))
    out = tmp_path / "out"
    from studies.cli import main

    with monkeypatch.context() as patch:  # keep the checkpoint, as an interrupted study's is
        patch.setattr(checkpoint, "clear", lambda out: None)
        assert main(["study", "midpoint", "--scene", str(scene), "--runs", "2", "--iterations", "3", "--out", str(out),
                     "--no-rrd", "--no-figures", "--quiet"]) == 0
    s = read_summary(out / "summary.json")
    assert s.study_fields["locked_task"] == "tip_on_vertical_line" and s.tip_drift["position_m"] <= 1e-6
    assert json.loads((out / ".checkpoint" / "run.json").read_text())["options"]["lock"] is None  # the scene's lock: read again
    resume = [sys.executable, "-m", "studies.cli", "study", "midpoint", "--resume", str(out), "--quiet"]
    lost = subprocess.run(resume, capture_output=True, text=True, cwd=ROOT, env={"PATH": "/usr/bin:/bin"})
    assert lost.returncode == 2 and "cannot import 'line_lock' from 'my_tasks'" in lost.stderr and "PYTHONPATH" in lost.stderr
    found = subprocess.run(resume, capture_output=True, text=True, cwd=ROOT, env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(tmp_path)})
    assert found.returncode == 0, found.stderr


@pytest.mark.slow
def test_the_custom_lock_example_records_its_lock_by_import_path(tmp_path, monkeypatch):
    from studies.examples import custom_lock
    from studies.runner import checkpoint

    monkeypatch.setattr(checkpoint, "clear", lambda out: None)
    summary = custom_lock.main(tmp_path, runs=2, iterations=3, rrd=False, figures=False, quiet=True)
    assert summary.study_fields["locked_task"] == "tip_on_vertical_line"
    assert json.loads((tmp_path / ".checkpoint" / "run.json").read_text())["options"]["lock"] == custom_lock.LOCK
