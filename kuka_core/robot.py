"""The robot model: a Pinocchio model + data, the end-effector frame and the limits.

`load_robot("iiwa14")` gives the bundled KUKA LBR iiwa 14 (Drake's current inertias and, by
default, its motors' rotor inertia); `"iiwa14-course"` the same kinematics with the course's
inertias and no rotor inertia; other names load an arm
from example-robot-data's URDF files (data only, no network), with extra joints such as
gripper fingers locked at their neutral position so every robot is a plain serial arm.

A `Robot` owns one `pinocchio.Data`, so it is **not thread-safe**: a thread that evaluates
kinematics or dynamics (the sim thread, a GUI callback) takes its own `robot.clone()`,
which gets its own copy of the model and fresh data.

Rotor inertia: a joint's motor rotor, seen through a gear of ratio N, adds
I_rotor·N² [kg·m²] to that joint's diagonal of M(q) (a joint "armature"). Pinocchio's
`model.armature` is exactly this term, and its ABA, CRBA, RNEA and computeMinverse include
it (Pinocchio ≥ 3). The iiwa's figures are Drake's (`IIWA14_ROTOR_INERTIA`); other arms have
no published rotor data, so they run links only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from .errors import KukaLabError

MODELS_DIR = Path(__file__).resolve().parent / "models"


COURSE_POSTURE = (1.0, 1.0, -1.0, -1.0, 1.0, 1.0, 1.0)
COURSE_GOALS = ((0.7, 0.2, 0.7), (0.3, 0.5, 0.9))
"""The course's two goals [m] (world frame): the iiwa14's default task."""
"""The course's null-space posture θ0 [rad] for the iiwa."""

IIWA14_GEAR_RATIO = (160.0, 160.0, 160.0, 160.0, 100.0, 160.0, 160.0)
"""Gear ratio N of joints 1–7 (Drake's iiwa14, PR #19344)."""
IIWA14_ROTOR_INERTIA = (1.321e-4, 1.321e-4, 1.321e-4, 1.321e-4, 1.321e-4, 4.54e-5, 4.54e-5)
"""Motor rotor inertia I_rotor of joints 1–7 [kg·m²] (Drake's iiwa14, estimated from hardware)."""
IIWA14_ARMATURE = tuple(round(i * n * n, 9) for i, n in zip(IIWA14_ROTOR_INERTIA, IIWA14_GEAR_RATIO, strict=True))
"""Reflected rotor inertia I_rotor·N² [kg·m²]: 3.38176 on joints 1–4, 1.321 on 5, 1.16224 on 6–7."""


class RotorInertiaError(KukaLabError, ValueError):
    """Rotor inertia asked for on an arm that has no rotor data."""


@dataclass(frozen=True)
class RobotSpec:
    """Where a robot's URDF lives and which frame is its end effector."""

    name: str
    urdf: str  # path relative to its root (bundled models dir or example-robot-data robots dir)
    ee_frame: str
    bundled: bool = False
    description: str = ""
    posture: tuple[float, ...] | None = None  # null-space posture θ0; None: mid-range of the joints
    armature: tuple[float, ...] | None = None  # reflected rotor inertia per joint [kg·m²]; None: no data
    rotor_inertia: bool = False  # whether `load_robot` applies `armature` by default
    # The default task: goals [m] in the world frame, each reachable by this arm from home
    # (tests/test_robot.py solves their IK for every robot); a Scenario without goals takes them.
    goals: tuple[tuple[float, float, float], ...] = COURSE_GOALS
    # A bundled robot whose joint limits (position, velocity, effort) and visual geometry this
    # one takes: the course's own file has no position limits and meshes that are not bundled.
    # The dynamics (inertias, joint frames) stay this URDF's own.
    proxy: str | None = None


ROBOTS: dict[str, RobotSpec] = {
    "iiwa14": RobotSpec("iiwa14", "iiwa14.urdf", "ee", True,
                        "KUKA LBR iiwa 14 R820, Drake's inertias and motor rotor inertia", COURSE_POSTURE,
                        IIWA14_ARMATURE, True),
    # The same arm: its motors are Drake's iiwa14's, so `rotor_inertia=True` applies those figures.
    "iiwa14-course": RobotSpec("iiwa14-course", "iiwa14-course.urdf", "ee", True, "iiwa14 with the course's inertias",
                               COURSE_POSTURE, IIWA14_ARMATURE, False),
    # The course's own file (righetti/ROB6003 Project2/urdf/iiwa.urdf, BSD-3: course-iiwa.LICENSE
    # beside it), unchanged: the exact figures of the course's simulator (kuka_lab.course).
    "iiwa14-course-exact": RobotSpec("iiwa14-course-exact", "course-iiwa.urdf", "contact", True,
                                     "the course's own iiwa URDF, unchanged (BSD-3, Ludovic Righetti)",
                                     COURSE_POSTURE, IIWA14_ARMATURE, False, proxy="iiwa14-course"),
    "panda": RobotSpec("panda", "panda_description/urdf/panda.urdf", "panda_hand_tcp", False, "Franka Emika Panda (7 DOF)"),
    # The course's goals are out of these arms' reach (0.4–290 mm short): goals of their own size.
    "ur5": RobotSpec("ur5", "ur_description/urdf/ur5_robot.urdf", "tool0", False, "Universal Robots UR5 (6 DOF)",
                     goals=((0.4, 0.3, 0.4), (0.3, -0.2, 0.5))),
    "xarm7": RobotSpec("xarm7", "xarm_description/urdf/xarm7.urdf", "link7", False, "UFACTORY xArm7 (7 DOF)",
                       goals=((0.45, 0.2, 0.45), (0.3, -0.25, 0.6))),
    "z1": RobotSpec("z1", "z1_description/urdf/z1.urdf", "link06", False, "Unitree Z1 (6 DOF)",
                    goals=((0.35, 0.1, 0.3), (0.25, -0.15, 0.4))),
}


def default_goals(robot: str) -> list[list[float]]:
    """The default task's goals [m] (world frame) of `robot`: its `RobotSpec.goals`, the
    course's for an arm without a spec (a URDF path: validation names it elsewhere)."""
    spec = ROBOTS.get(robot)
    return [list(map(float, g)) for g in (spec.goals if spec is not None else COURSE_GOALS)]


def symmetrize_upper(A: np.ndarray) -> np.ndarray:
    """A full symmetric matrix from one whose upper triangle is filled (CRBA, Minverse).

    Copies the upper triangle onto the lower one in place of a fresh np.triu sum, which
    matters in the 1 kHz loop (osc calls it twice per tick).
    """
    n = A.shape[0]
    lower = _LOWER.get(n)
    if lower is None:
        lower = _LOWER[n] = np.tril_indices(n, -1)
    A = np.array(A)
    A[lower] = A.T[lower]
    return A


_LOWER: dict[int, tuple[np.ndarray, np.ndarray]] = {}


class RobotLoadError(KukaLabError, ValueError):
    """A robot name, URDF file or end-effector frame could not be used."""


def example_robot_data_dir() -> Path | None:
    """Return the `robots/` folder of the installed example-robot-data package, if any.

    example-robot-data ≥ 4.4 installs its data under `cmeel.prefix/share/example-robot-data`
    next to pinocchio, with no Python loader; we find it relative to site-packages.
    """
    import site
    import sys

    roots = [Path(p) for p in site.getsitepackages() + [site.getusersitepackages()] + sys.path if p]
    for root in roots:
        candidate = root / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if candidate.is_dir():
            return candidate
    return None


def available_robots() -> list[str]:
    """Names `load_robot` can load on this machine (bundled ones always)."""
    erd = example_robot_data_dir()
    return [n for n, s in ROBOTS.items() if s.bundled or (erd is not None and (erd / s.urdf).is_file())]


@dataclass
class Robot:
    """A fixed-base serial arm: model, data, ee frame, limits (SI units throughout).

    Attributes:
        q_lower, q_upper: joint position limits [rad].
        v_max: joint velocity limits [rad/s].
        tau_max: joint torque (effort) limits [N·m].
        damping: viscous joint damping from the URDF [N·m·s/rad].
    """

    name: str
    model: pin.Model
    ee_frame: str
    urdf_path: Path
    package_dirs: list[str] = field(default_factory=list)
    visual_model: pin.GeometryModel | None = None
    data: pin.Data = field(init=False)
    ee_id: int = field(init=False)

    def __post_init__(self) -> None:
        self.model = self.model.copy()  # this Robot's own: the rotor switch must not leak into others
        if not self.model.existFrame(self.ee_frame):
            raise RobotLoadError(f"robot {self.name!r} has no frame {self.ee_frame!r}")
        self.data = self.model.createData()
        self.ee_id = self.model.getFrameId(self.ee_frame)
        self.q_lower = np.array(self.model.lowerPositionLimit, dtype=float)
        self.q_upper = np.array(self.model.upperPositionLimit, dtype=float)
        self.v_max = np.array(self.model.velocityLimit, dtype=float)
        self.tau_max = np.array(self.model.effortLimit, dtype=float)
        self.damping = np.array(self.model.damping, dtype=float)
        self.joint_names = [str(n) for n in self.model.names[1:]]

    @property
    def nq(self) -> int:
        """Number of joints (all revolute/prismatic with one DOF, so nq == nv)."""
        return int(self.model.nq)

    def clone(self) -> Robot:
        """An independent Robot: a copy of this model (armature included) and its own `Data`
        (one per thread, and a switch on one never changes another)."""
        return dataclasses.replace(self)

    # -- rotor inertia (joint armature) ----------------------------------------------------
    @property
    def rotor_data(self) -> np.ndarray | None:
        """The arm's reflected rotor inertia per joint [kg·m²] when it is known, else None."""
        spec = ROBOTS.get(self.name)
        if spec is None or spec.armature is None or len(spec.armature) != self.nq:
            return None
        return np.array(spec.armature, dtype=float)

    @property
    def armature(self) -> np.ndarray:
        """The armature in the model now [kg·m²] (zeros: links only)."""
        return np.array(self.model.armature, dtype=float)

    @property
    def rotor_inertia(self) -> bool:
        """Whether the model includes the motors' rotor inertia (any non-zero armature)."""
        return bool(np.any(self.armature != 0.0))

    def set_rotor_inertia(self, on: bool) -> None:
        """Put the reflected rotor inertia I_rotor·N² on M's diagonal (on) or remove it (off).

        Raises RotorInertiaError if `on` and this arm has no rotor data.
        """
        if on:
            data = self.rotor_data
            if data is None:
                raise RotorInertiaError(f"robot {self.name!r} has no rotor inertia data (only the iiwa14 arms do); "
                                        f"run it without --rotor-inertia")
            self.set_armature(data)
        else:
            self.set_armature(np.zeros(self.nq))

    def set_armature(self, armature: np.ndarray) -> None:
        """Set the joint armature [kg·m²] (n finite values ≥ 0), e.g. a session's recorded values."""
        arr = np.asarray(armature, dtype=float).reshape(-1)
        if arr.shape != (self.nq,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise ValueError(f"armature must be {self.nq} finite values ≥ 0 [kg·m²], got {arr.tolist()}")
        self.model.armature = arr
        self.data = self.model.createData()

    def with_rotor_inertia(self, on: bool) -> Robot:
        """A clone with the rotor inertia switched on or off (this Robot is unchanged)."""
        other = self.clone()
        other.set_rotor_inertia(on)
        return other

    def check_q(self, q: np.ndarray | Sequence[float], what: str = "q") -> np.ndarray:
        """Return `q` as a float array, or raise ValueError naming what is wrong."""
        arr = np.asarray(q, dtype=float).reshape(-1)
        if arr.shape != (self.nq,):
            raise ValueError(f"{what} must have {self.nq} values for {self.name}, got {arr.size}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{what} contains a non-finite value: {arr.tolist()}")
        return arr

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End-effector pose in the world: (position [m] shape (3,), rotation shape (3, 3))."""
        pin.framesForwardKinematics(self.model, self.data, q)
        placement = self.data.oMf[self.ee_id]
        return placement.translation.copy(), placement.rotation.copy()

    def ee_position(self, q: np.ndarray) -> np.ndarray:
        """End-effector position x(q) [m] in the world frame."""
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, self.ee_id).translation.copy()

    def position_jacobian(self, q: np.ndarray) -> np.ndarray:
        """3×n position Jacobian J(q) = ∂x/∂q of the ee point, world-aligned axes [m/rad].

        Also leaves the ee placement updated in `data.oMf[ee_id]`.
        """
        J = pin.computeFrameJacobian(self.model, self.data, q, self.ee_id, pin.LOCAL_WORLD_ALIGNED)
        return J[:3].copy()

    def position_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x(q), J(q)) with a single kinematics pass (the hot path of IK and controllers)."""
        J = pin.computeFrameJacobian(self.model, self.data, q, self.ee_id, pin.LOCAL_WORLD_ALIGNED)
        x = pin.updateFramePlacement(self.model, self.data, self.ee_id).translation.copy()
        return x, J[:3].copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Generalised gravity torque g(q) [N·m] (τ that holds the arm still)."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def gravity_jacobian(self, q: np.ndarray) -> np.ndarray:
        """∂g/∂q [N·m/rad] (n×n), Pinocchio's analytic derivative of g(q)."""
        return pin.computeGeneralizedGravityDerivatives(self.model, self.data, q).copy()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia M(q) [kg·m²], symmetric (CRBA fills the upper half only)."""
        return symmetrize_upper(pin.crba(self.model, self.data, q))

    def nonlinear_effects(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Coriolis, centrifugal and gravity torques h(q, q̇) = C(q, q̇)q̇ + g(q) [N·m]."""
        return pin.nonLinearEffects(self.model, self.data, q, dq).copy()

    def clamp(self, q: np.ndarray) -> np.ndarray:
        """`q` clipped into the joint limits."""
        return np.clip(q, self.q_lower, self.q_upper)

    def random_q(self, rng: np.random.Generator) -> np.ndarray:
        """A uniformly random joint vector inside the limits."""
        return rng.uniform(self.q_lower, self.q_upper)

    def default_posture(self) -> np.ndarray:
        """The null-space posture θ0 [rad]: the course's for the iiwa, else mid-range of
        each joint (the course's iiwa posture breaks e.g. the panda's joint-4 limits)."""
        spec = ROBOTS.get(self.name)
        if spec is not None and spec.posture is not None and len(spec.posture) == self.nq:
            return np.array(spec.posture, dtype=float)
        return 0.5 * (self.q_lower + self.q_upper)

    def home(self) -> np.ndarray:
        """The home configuration q = 0 (clamped into the limits for arms where 0 is outside)."""
        return self.clamp(np.zeros(self.nq))


def _lock_extra_joints(model: pin.Model, visual: pin.GeometryModel | None, keep: int) -> tuple[pin.Model, pin.GeometryModel | None]:
    """Lock every joint after the first `keep` actuated ones (grippers), at neutral."""
    if model.njoints - 1 <= keep:
        return model, visual
    lock = list(range(keep + 1, model.njoints))
    q0 = pin.neutral(model)
    if visual is None:
        return pin.buildReducedModel(model, lock, q0), None
    reduced, (reduced_visual,) = pin.buildReducedModel(model, [visual], lock, q0)
    return reduced, reduced_visual


def load_urdf(path: str | Path, ee_frame: str, name: str | None = None, package_dirs: list[str] | None = None,
              n_arm_joints: int | None = None, with_visuals: bool = True) -> Robot:
    """Load any fixed-base URDF arm; joints beyond `n_arm_joints` are locked."""
    path = Path(path)
    if not path.is_file():
        raise RobotLoadError(f"URDF file not found: {path}")
    dirs = list(package_dirs or [])
    try:
        model = pin.buildModelFromUrdf(str(path))
        visual = pin.buildGeomFromUrdf(model, str(path), pin.GeometryType.VISUAL, package_dirs=dirs) if with_visuals else None
    except Exception as exc:  # Pinocchio raises plain RuntimeError/ValueError with long C++ text
        raise RobotLoadError(f"could not parse URDF {path}: {str(exc).splitlines()[0]}") from exc
    if n_arm_joints is not None:
        model, visual = _lock_extra_joints(model, visual, n_arm_joints)
    return Robot(name or path.stem, model, ee_frame, path, dirs, visual)


# Actuated arm joints to keep per example-robot-data arm (the rest are gripper fingers).
_ARM_JOINTS = {"panda": 7, "ur5": 6, "xarm7": 7, "z1": 6}


def load_robot(name: str = "iiwa14", with_visuals: bool = True, rotor_inertia: bool | None = None) -> Robot:
    """Load a robot by name (see `ROBOTS`); raises RobotLoadError with a usable sentence.

    `rotor_inertia`: None takes the arm's default (on for iiwa14, off for iiwa14-course and
    the arms without rotor data); True on an arm without rotor data raises RotorInertiaError.
    """
    if name not in ROBOTS:
        raise RobotLoadError(f"unknown robot {name!r}; choose one of: {', '.join(ROBOTS)}")
    spec = ROBOTS[name]
    if rotor_inertia and spec.armature is None:
        raise RotorInertiaError(f"robot {name!r} has no rotor inertia data (only the iiwa14 arms do); "
                                f"run it without --rotor-inertia")
    on = spec.rotor_inertia if rotor_inertia is None else bool(rotor_inertia)
    robot = _load_robot_links(spec, with_visuals)
    if on:
        robot.set_rotor_inertia(True)
    return robot


def _load_robot_links(spec: RobotSpec, with_visuals: bool) -> Robot:
    """The arm of `spec` as its URDF gives it (no armature)."""
    name = spec.name
    if spec.proxy is not None:
        return _load_with_proxy(spec, with_visuals)
    if spec.bundled:
        return load_urdf(MODELS_DIR / spec.urdf, spec.ee_frame, name, [str(MODELS_DIR)], None, with_visuals)
    erd = example_robot_data_dir()
    if erd is None:
        raise RobotLoadError(f"robot {name!r} needs the example-robot-data package (pip install example-robot-data)")
    # package://example-robot-data/robots/... URIs resolve against the folder above `share/`.
    return load_urdf(erd / spec.urdf, spec.ee_frame, name, [str(erd.parent.parent)], _ARM_JOINTS.get(name), with_visuals)


def _load_with_proxy(spec: RobotSpec, with_visuals: bool) -> Robot:
    """`spec`'s URDF for the dynamics, with the limits and visual geometry of `spec.proxy`
    (the same kinematic chain: its geometry objects hang on the same joint indices)."""
    assert spec.proxy is not None
    proxy = _load_robot_links(ROBOTS[spec.proxy], with_visuals)
    own = load_urdf(MODELS_DIR / spec.urdf, spec.ee_frame, spec.name, [str(MODELS_DIR)], None, with_visuals=False)
    model = own.model.copy()
    if model.nq != proxy.nq:
        raise RobotLoadError(f"robot {spec.name!r} has {model.nq} joints but its proxy {spec.proxy!r} has {proxy.nq}")
    model.lowerPositionLimit = proxy.model.lowerPositionLimit.copy()
    model.upperPositionLimit = proxy.model.upperPositionLimit.copy()
    model.velocityLimit = proxy.model.velocityLimit.copy()
    model.effortLimit = proxy.model.effortLimit.copy()
    return Robot(spec.name, model, spec.ee_frame, own.urdf_path, own.package_dirs, proxy.visual_model)
