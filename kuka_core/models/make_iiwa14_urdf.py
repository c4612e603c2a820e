"""Write the two iiwa14 URDF files from the published figures in ROBOT.md.

Run ``python -m kuka_core.models.make_iiwa14_urdf`` after changing a figure; the generated
``iiwa14.urdf`` and ``iiwa14-course.urdf`` are committed so a user never needs this script.
Both files share one kinematic table (`JOINTS`) and differ only in the inertial table, so
the kinematics cannot drift apart between the realistic and the course variant.

Units: metres, radians, kilograms, kg·m², N·m, rad/s.
"""

from __future__ import annotations

import math
from pathlib import Path

PI = math.pi
HERE = Path(__file__).resolve().parent

# (parent, child, origin xyz, origin rpy, limit ±rad, effort N·m, velocity rad/s)
JOINTS: list[tuple[str, str, tuple[float, float, float], tuple[float, float, float], float, float, float]] = [
    ("link_0", "link_1", (0, 0, 0.1575), (0, 0, 0), 2.96706, 320, 1.48353),
    ("link_1", "link_2", (0, 0, 0.2025), (PI / 2, 0, PI), 2.09440, 320, 1.48353),
    ("link_2", "link_3", (0, 0.2045, 0), (PI / 2, 0, PI), 2.96706, 176, 1.74533),
    ("link_3", "link_4", (0, 0, 0.2155), (PI / 2, 0, 0), 2.09440, 176, 1.30900),
    ("link_4", "link_5", (0, 0.1845, 0), (-PI / 2, PI, 0), 2.96706, 110, 2.26893),
    ("link_5", "link_6", (0, 0, 0.2155), (PI / 2, 0, 0), 2.09440, 40, 2.35619),
    ("link_6", "link_7", (0, 0.081, 0), (-PI / 2, PI, 0), 3.05433, 40, 2.35619),
]
EE_OFFSET = (0.0, 0.0, 0.04)  # link_7 → ee, fixed
JOINT_DAMPING = 0.5  # N·m·s/rad, published viscous damping (a simulator option, off by default)

# mass, com, (ixx, iyy, izz), (ixy, ixz, iyz)
Inertial = tuple[float, tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
PUBLISHED: dict[str, Inertial] = {
    "link_0": (5.0, (-0.1, 0, 0.07), (0.05, 0.06, 0.03), (0, 0, 0)),
    "link_1": (5.76, (0, -0.03, 0.12), (0.033, 0.0333, 0.0123), (0, 0, 0)),
    "link_2": (6.35, (0.0003, 0.059, 0.042), (0.0305, 0.0304, 0.011), (0, 0, 0)),
    "link_3": (3.5, (0, 0.03, 0.13), (0.025, 0.0238, 0.0076), (0, 0, 0)),
    "link_4": (3.5, (0, 0.067, 0.034), (0.017, 0.0164, 0.006), (0, 0, 0)),
    "link_5": (3.5, (0.0001, 0.021, 0.076), (0.01, 0.0087, 0.00449), (0, 0, 0)),
    "link_6": (1.8, (0, 0.0006, 0.0004), (0.0049, 0.0047, 0.0036), (0, 0, 0)),
    "link_7": (1.2, (0, 0, 0.02), (0.001, 0.001, 0.001), (0, 0, 0)),
}
COURSE: dict[str, Inertial] = {
    "link_0": (8.0, (0, 0, 0), (0.00095, 0.00133, 0.00118), (0, 0, -0.00006)),
    "link_1": (4.0, (0, 0, 0), (0.00095, 0.00133, 0.00118), (0, 0, -0.00006)),
    "link_2": (4.0, (0.0001, 0.2092, 0.0473), (0.00986, 0.00145, 0.00951), (0, 0, 0.00096)),
    "link_3": (4.0, (0.2092, 0.0001, -0.0473), (0.00145, 0.00986, 0.00951), (0, -0.00096, 0)),
    "link_4": (4.0, (-0.0126, -0.0001, 0.0545), (0.00100, 0.00133, 0.00118), (0, 0, 0.00006)),
    "link_5": (3.0, (0.0126, 0.0001, 0.0545), (0.00100, 0.00133, 0.00118), (0, 0, -0.00001)),
    "link_6": (2.0, (-0.004, -0.05, 0.0663), (0.00416, 0.00354, 0.00104), (0, 0, 0)),
    "link_7": (1.057, (-0.0473, 0.00378, 0.12231), (0.003984, 0.004738, 0.001211), (0.000011, 0.000235, -0.000019)),
}

WHITE = ("iiwa_white", (0.93, 0.93, 0.92, 1.0))
GREY = ("iiwa_grey", (0.55, 0.56, 0.58, 1.0))
ORANGE = ("kuka_orange", (1.0, 108 / 255, 10 / 255, 1.0))

# Visual primitives per link, in the link frame: each segment runs from the link origin
# to the next joint's origin. The drive housing sits on the link's own joint axis (z):
# a roll joint (axis along the arm: 1, 3, 5, 7) gets an orange band around the arm; a
# pitch joint (axis across the arm: 2, 4, 6) gets a white drum across the arm with orange
# side covers, which is what makes the silhouette read as an iiwa rather than a tube.
SEGMENT_RADIUS = {"link_1": 0.07, "link_2": 0.07, "link_3": 0.065, "link_4": 0.065,
                  "link_5": 0.06, "link_6": 0.055, "link_7": 0.045}


def _f(x: float) -> str:
    return repr(float(x)) if x != int(x) else str(int(x))


def _xyz(v: tuple[float, ...]) -> str:
    return " ".join(_f(x) for x in v)


def _visual(geom: str, xyz: tuple[float, ...], rpy: tuple[float, ...], material: tuple) -> str:
    return (f'    <visual>\n      <origin xyz="{_xyz(xyz)}" rpy="{_xyz(rpy)}"/>\n'
            f'      <geometry>{geom}</geometry>\n      <material name="{material[0]}"/>\n    </visual>\n')


def _cylinder(radius: float, length: float) -> str:
    return f'<cylinder radius="{_f(round(radius, 6))}" length="{_f(round(length, 6))}"/>'


def _link_visuals(link: str, next_origin: tuple[float, float, float] | None) -> str:
    out = ""
    if link == "link_0":
        # Base: a squat grey plate with a white drum, as the iiwa's base.
        out += _visual(_cylinder(0.11, 0.04), (0, 0, 0.02), (0, 0, 0), GREY)
        out += _visual(_cylinder(0.085, 0.12), (0, 0, 0.1), (0, 0, 0), WHITE)
        return out
    r = SEGMENT_RADIUS[link]
    if next_origin is None:
        # Joint 7 and the tool flange: orange band, short white body, grey tool plate.
        out += _visual(_cylinder(r * 1.06, r * 0.5), (0, 0, 0), (0, 0, 0), ORANGE)
        out += _visual(_cylinder(r * 0.92, 0.012), (0, 0, 0.006), (0, 0, 0), WHITE)
        out += _visual(_cylinder(r * 0.8, 0.028), (0, 0, 0.026), (0, 0, 0), GREY)
        return out
    x, y, z = next_origin
    length = math.sqrt(x * x + y * y + z * z)
    along_axis = abs(z) > abs(y)  # the segment runs along this link's joint axis: a roll joint
    if along_axis:
        out += _visual(_cylinder(r * 1.06, r * 0.5), (0, 0, 0), (0, 0, 0), ORANGE)
    else:
        out += _visual(_cylinder(r, r * 2.0), (0, 0, 0), (0, 0, 0), WHITE)
        out += _visual(_cylinder(r * 0.78, r * 2.0 + 0.008), (0, 0, 0), (0, 0, 0), ORANGE)
    # A URDF cylinder is along its local z; a segment along y needs a roll of -π/2.
    rpy = (0, 0, 0) if along_axis else (-PI / 2, 0, 0)
    out += _visual(_cylinder(r * 0.92, length), (x / 2, y / 2, z / 2), rpy, WHITE)
    return out


def _inertial(inr: Inertial) -> str:
    m, com, (ixx, iyy, izz), (ixy, ixz, iyz) = inr
    return (f'    <inertial>\n      <origin xyz="{_xyz(com)}" rpy="0 0 0"/>\n      <mass value="{_f(m)}"/>\n'
            f'      <inertia ixx="{_f(ixx)}" ixy="{_f(ixy)}" ixz="{_f(ixz)}" iyy="{_f(iyy)}" iyz="{_f(iyz)}" izz="{_f(izz)}"/>\n'
            f'    </inertial>\n')


def make_urdf(name: str, inertials: dict[str, Inertial]) -> str:
    """Return the URDF text of the iiwa14 with the given inertial table."""
    out = [f'<?xml version="1.0"?>\n<!-- Generated by kuka_core/models/make_iiwa14_urdf.py from ROBOT.md; do not edit. -->\n'
           f'<robot name="{name}">\n']
    for mat_name, rgba in (WHITE, GREY, ORANGE):
        out.append(f'  <material name="{mat_name}"><color rgba="{_xyz(rgba)}"/></material>\n')
    links = ["link_0"] + [j[1] for j in JOINTS]
    next_origin = {j[0]: j[2] for j in JOINTS}
    next_origin["link_7"] = None  # type: ignore[assignment]
    for link in links:
        out.append(f'  <link name="{link}">\n{_inertial(inertials[link])}{_link_visuals(link, next_origin.get(link))}  </link>\n')
    for i, (parent, child, xyz, rpy, lim, effort, vel) in enumerate(JOINTS, start=1):
        out.append(
            f'  <joint name="joint_{i}" type="revolute">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
            f'    <origin xyz="{_xyz(xyz)}" rpy="{_xyz(rpy)}"/>\n    <axis xyz="0 0 1"/>\n'
            f'    <limit lower="{_f(-lim)}" upper="{_f(lim)}" effort="{_f(effort)}" velocity="{_f(vel)}"/>\n'
            f'    <dynamics damping="{_f(JOINT_DAMPING)}" friction="0"/>\n  </joint>\n')
    out.append('  <link name="ee"/>\n')
    out.append(f'  <joint name="ee_joint" type="fixed">\n    <parent link="link_7"/>\n    <child link="ee"/>\n'
               f'    <origin xyz="{_xyz(EE_OFFSET)}" rpy="0 0 0"/>\n  </joint>\n')
    out.append("</robot>\n")
    return "".join(out)


def main() -> None:
    (HERE / "iiwa14.urdf").write_text(make_urdf("iiwa14", PUBLISHED))
    (HERE / "iiwa14-course.urdf").write_text(make_urdf("iiwa14-course", COURSE))


if __name__ == "__main__":
    main()
