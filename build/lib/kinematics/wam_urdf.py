"""Write the Barrett WAM 7-DOF URDF from its published DH table (WAM Arm User's Manual).

Standard DH, A_i = Rz(θ_i)·Tz(d_i)·Tx(a_i)·Rx(α_i): joint 1 sits at the root (DH frame 0, the
shoulder), joint i+1 at xyz = (a_i, 0, d_i), rpy = (α_i, 0, 0) in link i, every axis z, and the tool
plate a fixed frame at (a_7, 0, d_7). Run ``python -m kinematics.wam_urdf`` to regenerate
``kinematics/data/wam7.urdf`` (a test checks the shipped file matches).
"""

from __future__ import annotations

import math
from pathlib import Path

# (a [m], alpha [rad], d [m], lower [rad], upper [rad]) for joints 1..7.
WAM_DH = (
    (0.0, -math.pi / 2, 0.0, -2.6, 2.6),
    (0.0, math.pi / 2, 0.0, -2.0, 2.0),
    (0.045, -math.pi / 2, 0.55, -2.8, 2.8),
    (-0.045, math.pi / 2, 0.0, -0.9, 3.1),
    (0.0, -math.pi / 2, 0.3, -4.76, 1.24),
    (0.0, math.pi / 2, 0.0, -1.6, 1.6),
    (0.0, 0.0, 0.06, -3.0, 3.0),
)

URDF_PATH = Path(__file__).with_name("data") / "wam7.urdf"


def _link(name: str) -> str:
    # Small placeholder inertia: the project uses kinematics only.
    return (
        f'  <link name="{name}">\n'
        '    <inertial><mass value="1.0"/><origin xyz="0 0 0"/>'
        '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>\n'
        "  </link>\n"
    )


def wam_urdf_text() -> str:
    """The URDF document (a string) of the WAM arm with a fixed ``tool`` frame at the flange."""
    parts = ['<?xml version="1.0"?>\n<robot name="wam7">\n', _link("base")]
    origin_xyz, origin_rpy, parent = (0.0, 0.0, 0.0), 0.0, "base"
    for i, (a, alpha, d, lower, upper) in enumerate(WAM_DH, start=1):
        child = f"link{i}"
        parts.append(_link(child))
        parts.append(
            f'  <joint name="joint{i}" type="revolute">\n'
            f'    <parent link="{parent}"/><child link="{child}"/>\n'
            f'    <origin xyz="{origin_xyz[0]!r} {origin_xyz[1]!r} {origin_xyz[2]!r}" rpy="{origin_rpy!r} 0 0"/>\n'
            '    <axis xyz="0 0 1"/>\n'
            f'    <limit lower="{lower!r}" upper="{upper!r}" effort="100" velocity="3"/>\n'
            "  </joint>\n"
        )
        origin_xyz, origin_rpy, parent = (a, 0.0, d), alpha, child
    parts.append(_link("tool"))
    parts.append(
        '  <joint name="tool_joint" type="fixed">\n'
        f'    <parent link="{parent}"/><child link="tool"/>\n'
        f'    <origin xyz="{origin_xyz[0]!r} {origin_xyz[1]!r} {origin_xyz[2]!r}" rpy="{origin_rpy!r} 0 0"/>\n'
        "  </joint>\n</robot>\n"
    )
    return "".join(parts)


if __name__ == "__main__":
    URDF_PATH.write_text(wam_urdf_text())
    print(f"wrote {URDF_PATH}")
