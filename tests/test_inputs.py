"""Scene and demonstration files: every malformed input is a clear error naming what is wrong."""


import pytest

from studies.pipeline.demo import DemonstrationError, load_demonstration
from studies.registry import load_scene
from studies.pipeline.scene import DEFAULT_SCENE, SceneError


def edited_scene(tmp_path, old, new):
    text = DEFAULT_SCENE.read_text()
    assert old in text
    path = tmp_path / "scene.toml"
    path.write_text(text.replace(old, new).replace("../data/wam_demo.csv", str(DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv")))
    return path


def test_default_scene_loads():
    scene = load_scene()
    assert len(scene.rewards.viapoints) == 3 and scene.robot.modules == 3 and scene.policy.components == 3
    assert scene.demonstration.file.is_file()


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("alpha = 20.0", "alfa = 20.0", r"unknown key\(s\) \['alfa'\] in \[rewards\]"),
        ("\nradius = 0.04\n", "\n", r"missing key\(s\) \['radius'\] in \[obstacle\]"),
        ("[robot]", "[robots]", "unknown section"),
        ("modules = 3", "modules = 2.5", r"\[robot\] modules must be an integer"),
        ("rest_length = 0.1", "rest_length = -0.1", "positive"),
        ("center = [0.38, -0.04, 0.45]", "center = [0.38, -0.04]", r"\[obstacle\] center must be \[x, y, z\]"),
        ("viapoints = [2, 3]", "viapoints = [2, 7]", r"\[midpoint\] viapoints must be distinct indices in 1..3"),
        ("name = \"paper\"", "name = \"paper", "not valid TOML"),
        ("name = \"paper\"", "name = [\"paper\"]", r"'name' must be a string, got \['paper'\]"),
        ("name = \"paper\"", "", "missing 'name'"),
    ],
)
def test_bad_scene(tmp_path, old, new, message):
    with pytest.raises(SceneError, match=message):
        load_scene(edited_scene(tmp_path, old, new))


def test_missing_scene(tmp_path):
    with pytest.raises(SceneError, match="not found"):
        load_scene(tmp_path / "nothing.toml")


def demo_lines():
    return (DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv").read_text().splitlines()


def scaled_time(line: str, factor: float, shift: float = 0.0) -> str:
    t, *joints = line.split(",")
    return ",".join([repr(float(t) * factor + shift), *joints])


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda lines: ["time,q1,q2,q3,q4,q5,q6,q7"] + lines[1:], "line 1: header"),
        (lambda lines: lines[:3] + [lines[3] + ",0.1"] + lines[4:], "line 4: 9 values, expected 8"),
        (lambda lines: lines[:4] + [lines[2]] + lines[5:], "line 5: time .* does not increase"),
        (lambda lines: lines[:5] + ["0.5,nan,0,0,0,0,0,0"] + lines[6:], "line 6: values must be finite"),
        (lambda lines: lines[:6] + ["0.13,0,0,0,3.5,0,0,0"] + lines[7:], r"line 7: q4 \(joint4\) = 3.5 rad is outside its limits"),
        (lambda lines: lines[:7] + ["0.15,a,0,0,0,0,0,0"] + lines[8:], "line 8: not all values are numbers"),
        (lambda lines: lines[:2], "at least 2 samples"),
        (lambda lines: [lines[0]] + [scaled_time(line, 1e-300) for line in lines[1:]], r"lasts 8e-300 s .* expected 0.01 to 10000 s"),
        (lambda lines: lines[:-1] + [scaled_time(lines[-1], 1e300)], r"lasts 8e\+300 s"),  # one sample far off
        (lambda lines: [lines[0], scaled_time(lines[1], 1.0, -1e308)] + lines[2:-1] + [scaled_time(lines[-1], 0.0, 1e308)],
         "lasts inf s"),  # a span beyond the largest float
    ],
)
@pytest.mark.filterwarnings("error")  # one error, no warnings before it
def test_bad_demonstration(tmp_path, edit, message):
    path = tmp_path / "demo.csv"
    path.write_text("\n".join(edit(demo_lines())) + "\n")
    with pytest.raises(DemonstrationError, match=message):
        load_demonstration(path)


def test_a_byte_order_mark_is_read_as_the_file_without_it(tmp_path):
    """Some editors begin UTF-8 files with a byte-order mark: the same scene and demonstration."""
    import numpy as np

    scene, demo = tmp_path / "with_bom.toml", tmp_path / "with_bom.csv"
    plain = edited_scene(tmp_path, "alpha = 20.0", "alpha = 20.0")
    scene.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    demo.write_bytes(b"\xef\xbb\xbf" + (DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv").read_bytes())
    assert plain.read_bytes()[:3] != b"\xef\xbb\xbf" and load_scene(scene).rewards == load_scene(plain).rewards
    np.testing.assert_array_equal(load_demonstration(demo).joints, load_demonstration(DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv").joints)


def test_times_count_from_the_first_sample(tmp_path):
    """A demonstration logged with a clock's timestamps (seconds since 1970) is the same motion."""
    import numpy as np

    lines = demo_lines()
    path = tmp_path / "timestamps.csv"
    path.write_text("\n".join([lines[0]] + [scaled_time(line, 1.0, 1.7e9) for line in lines[1:]]) + "\n")
    shifted, shipped = load_demonstration(path), load_demonstration(DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv")
    assert shifted.t[0] == 0.0 and shipped.t[0] == 0.0
    np.testing.assert_allclose(shifted.t, shipped.t, atol=1e-6)  # (1.7e9 s holds times to 2.4e-7 s)
    np.testing.assert_array_equal(shifted.joints, shipped.joints)


def test_demonstration_loads_and_resamples():
    demo = load_demonstration(DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv")
    t, joints = demo.resampled(200)
    assert t.shape == (200,) and joints.shape == (200, 7) and t[0] == 0.0 and t[-1] == demo.t[-1]


@pytest.mark.slow
def test_shipped_demonstration_is_the_generator_output_and_fits_the_scene():
    """make_demo regenerates the CSV; the path passes near (not through) via-points 2 and 3,
    far from 1, and no WAM link (grown by the scene's link radius) touches the obstacle."""
    import numpy as np

    from generated import assert_is_generator_output
    from kinematics import WamArm
    from policy import ObstacleReward
    from studies.tools.make_demo import PHASES, WAYPOINTS

    arm = WamArm()
    shipped = load_demonstration(DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv", arm)
    assert_is_generator_output(arm, shipped, WAYPOINTS, PHASES)
    scene = load_scene()
    tool = arm.tool_positions(shipped.joints)
    distance = [np.linalg.norm(tool - v, axis=1).min() for v in scene.rewards.viapoints]
    assert distance[0] > 0.3 and all(0.02 < d < 0.04 for d in distance[1:])
    obstacle = ObstacleReward(np.array(scene.obstacle.center), scene.obstacle.radius, scene.demonstration.link_radius)
    midpoint = scene.section("midpoint")
    midpoint_obstacle = ObstacleReward(np.array(midpoint.obstacle_center), midpoint.obstacle_radius,
                                       scene.demonstration.link_radius)
    links = arm.link_points(shipped.joints)
    assert obstacle.clearance(links).min() > 0 and midpoint_obstacle.clearance(links).min() > 0


def test_a_demonstration_that_does_not_move_the_tool_is_an_error(tmp_path):
    from studies.pipeline.setup import StudySpec
    from studies.builtin.tip import STUDY

    path = tmp_path / "still.csv"
    path.write_text("t,q1,q2,q3,q4,q5,q6,q7\n0,0,0,0,1.5,0,0,0\n1,0,0,0,1.5,0,0,0\n2,0.0001,0,0,1.5,0,0,0\n")
    with pytest.raises(DemonstrationError, match=r"the tool moves 0\.\d mm in all"):
        STUDY.setup(StudySpec("tip", demo_path=path))
