"""Is a shipped demonstration what ``studies.tools.make_demo`` makes? Checked in a fraction of the
generator's time: the whole tool path, and the joint solution in windows spread over the motion."""

import numpy as np

from studies.tools.make_demo import POSTURE, demonstration_path, position_ik

WINDOWS, WINDOW = 4, 12  # windows of samples solved again, first, last and between


def assert_is_generator_output(arm, shipped, waypoints, phases) -> None:
    """``shipped`` (a Demonstration) against the generator: its times and tool path (to the IK's
    1e-6 m check), and the IK's joints in each window warm-started, as the generator is, from the
    sample before it (the first window from the relaxed posture). The generator tracks its
    targets one after the other, so a window solved from the shipped sample before it gives the
    shipped joints if the generator gave them (to the CSV's 1e-10 rad)."""
    t, path = demonstration_path(waypoints, phases)
    np.testing.assert_allclose(shipped.t, t, atol=1e-9)
    np.testing.assert_allclose(arm.tool_positions(shipped.joints), path, atol=1e-6)
    for start in np.linspace(0, len(t) - WINDOW, WINDOWS).round().astype(int):
        q0 = POSTURE if start == 0 else shipped.joints[start - 1]
        np.testing.assert_allclose(position_ik(arm, path[start:start + WINDOW], q0), shipped.joints[start:start + WINDOW],
                                   atol=1e-9, err_msg=f"samples {start}..{start + WINDOW - 1}")
