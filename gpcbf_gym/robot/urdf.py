"""Find an arm's URDF and write resolved copies of it that Pinocchio and PyBullet both read.

example-robot-data installs its files under
``<site-packages>/cmeel.prefix/share/example-robot-data`` and refers to its meshes with
``package://example-robot-data/...`` paths, which PyBullet does not resolve.
:func:`resolved_urdf` writes a copy of a :class:`~gpcbf_gym.robot.spec.RobotSpec`'s URDF with

* absolute mesh paths (``package://example-robot-data/`` and paths relative to the file);
* the spec's held joints (``fixed_joints``: fingers, a gripper) made ``fixed`` at their
  position: the joint's origin is composed with its motion at that position (a rotation about
  the axis, or a translation along it), and its ``limit``, ``axis``, ``dynamics`` and ``mimic``
  elements dropped;
* its actuated ``continuous`` joints made ``revolute`` within the spec's position limits
  (one angle per joint for Pinocchio, whose continuous joint takes ``(cos, sin)``);
* an explicit zero ``<inertial>`` in every link of the chain that has none (a frame such as
  xArm7's ``link_eef``): URDF reads a link without one as massless, as Pinocchio does, but
  PyBullet gives it 1 kg and a unit inertia (1 kg m^2), which added 1 to every diagonal entry of
  xArm7's mass matrix (|M| = 0.4 at home); with the zero inertial the two agree to 1e-11;
* optionally an extra payload link rigidly attached at the tool frame,

so that the model and the plant read the very same rigid chain. Nothing is downloaded.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from gpcbf_gym.robot.spec import RobotSpec

URDF_ENV_VAR = "GPCBF_GYM_ROBOT_DATA"
"""Environment variable that overrides where the ``example-robot-data`` share folder is."""

_PROBE = Path("robots/ur_description/urdf/ur3_robot.urdf")
_PACKAGE_PREFIX = "package://example-robot-data/"
PAYLOAD_LINK = "payload_link"
"""Name of the link that carries an unknown payload (child of the tool frame's link)."""


def robot_data_dir() -> Path:
    """Return the ``example-robot-data`` share folder (the one holding ``robots/``).

    Raises:
        FileNotFoundError: if the package is not installed and ``GPCBF_GYM_ROBOT_DATA`` is unset.
    """
    override = os.environ.get(URDF_ENV_VAR)
    candidates = [Path(override)] if override else []
    for entry in sys.path:
        base = Path(entry or ".")
        candidates.append(base / "cmeel.prefix" / "share" / "example-robot-data")
        for parent in (base, *base.parents):
            if parent.name == "cmeel.prefix":
                candidates.append(parent / "share" / "example-robot-data")
                break
    for candidate in candidates:
        if (candidate / _PROBE).is_file():
            return candidate
    raise FileNotFoundError(
        "example-robot-data not found: install the 'example-robot-data' package "
        f"(pip install example-robot-data) or set {URDF_ENV_VAR} to its share folder; "
        f"looked for {_PROBE} in {len(candidates)} places"
    )


def _payload_link(root: ET.Element, parent: str, payload_kg: float) -> None:
    # A solid sphere of 2 cm radius centred on the tool frame: I = 2/5 m r^2.
    inertia = repr(0.4 * payload_kg * 0.02**2)
    link = ET.SubElement(root, "link", name=PAYLOAD_LINK)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "mass", value=repr(payload_kg))
    ET.SubElement(inertial, "origin", rpy="0 0 0", xyz="0 0 0")
    ET.SubElement(
        inertial, "inertia", ixx=inertia, ixy="0", ixz="0", iyy=inertia, iyz="0", izz=inertia
    )
    joint = ET.SubElement(root, "joint", name=f"{parent}-payload_fixed_joint", type="fixed")
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=PAYLOAD_LINK)
    ET.SubElement(joint, "origin", rpy="0 0 0", xyz="0 0 0")


def _rotation(rpy: np.ndarray) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _rpy(rotation: np.ndarray) -> tuple[float, float, float]:
    pitch = float(np.arcsin(-np.clip(rotation[2, 0], -1.0, 1.0)))
    if abs(rotation[2, 0]) < 1.0 - 1e-12:
        roll = float(np.arctan2(rotation[2, 1], rotation[2, 2]))
        yaw = float(np.arctan2(rotation[1, 0], rotation[0, 0]))
    else:  # gimbal lock: put everything in yaw
        roll, yaw = 0.0, float(np.arctan2(-rotation[0, 1], rotation[1, 1]))
    return roll, pitch, yaw


def _vector(element: ET.Element | None, key: str, default: str) -> np.ndarray:
    text = default if element is None else element.get(key, default)
    return np.array([float(v) for v in text.split()], dtype=np.float64)


def _hold(joint: ET.Element, position: float) -> None:
    """Make ``joint`` fixed at ``position``: origin = origin * motion(axis, position)."""
    origin = joint.find("origin")
    xyz, rpy = _vector(origin, "xyz", "0 0 0"), _vector(origin, "rpy", "0 0 0")
    axis = _vector(joint.find("axis"), "xyz", "1 0 0")
    axis = axis / np.linalg.norm(axis)
    rotation = _rotation(rpy)
    if joint.get("type") == "prismatic":
        xyz = xyz + rotation @ (axis * position)
    else:  # Rodrigues: rotation about the unit axis by the angle
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        turn = np.eye(3) + np.sin(position) * k + (1.0 - np.cos(position)) * (k @ k)
        rpy = np.array(_rpy(rotation @ turn))
    for tag in ("limit", "axis", "dynamics", "mimic", "safety_controller", "calibration"):
        for child in joint.findall(tag):
            joint.remove(child)
    if origin is None:
        origin = ET.SubElement(joint, "origin")
    origin.set("xyz", " ".join(repr(float(v)) for v in xyz))
    origin.set("rpy", " ".join(repr(float(v)) for v in rpy))
    joint.set("type", "fixed")


def urdf_xml(spec: RobotSpec, payload_kg: float = 0.0) -> str:
    """``spec``'s URDF text with absolute mesh paths, its held joints fixed and, if
    ``payload_kg > 0``, a payload at the tool frame (module docstring).

    Args:
        spec: the arm.
        payload_kg: point-like payload mass rigidly attached at the tool frame, kg (>= 0).

    Raises:
        ValueError: a negative or non-finite payload, or a URDF that cannot be read or parsed
            or lacks a joint the spec names.
    """
    if not payload_kg >= 0.0 or not float(payload_kg) < float("inf"):
        raise ValueError(f"payload_kg must be finite and >= 0, got {payload_kg}")
    path = spec.urdf_path()
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"cannot read the URDF of {spec.name!r} at {path}: {error}") from error
    if _PACKAGE_PREFIX in text:
        text = text.replace(_PACKAGE_PREFIX, robot_data_dir().as_posix() + "/")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as error:
        raise ValueError(f"cannot parse the URDF of {spec.name!r} at {path}: {error}") from error
    for mesh in root.iter("mesh"):
        filename = mesh.get("filename", "")
        if filename and "://" not in filename and not Path(filename).is_absolute():
            mesh.set("filename", (path.parent / filename).resolve().as_posix())
    joints = {str(j.get("name")): j for j in root.findall("joint")}
    missing = [name for name in (*spec.joints, *spec.fixed_joints) if name not in joints]
    if missing:
        raise ValueError(f"the URDF of {spec.name!r} ({path}) has no joints named {missing}")
    for name, position in spec.fixed_joints.items():
        _hold(joints[name], position)
    for name, (lower, upper) in zip(spec.joints, spec.position_limits, strict=True):
        _bounded(joints[name], lower, upper)
    _massless_links(root)
    if payload_kg > 0.0:
        _payload_link(root, spec.tool_frame, float(payload_kg))
    return ET.tostring(root, encoding="unicode")


def _bounded(joint: ET.Element, lower: float, upper: float) -> None:
    """A ``continuous`` joint as a ``revolute`` one within the spec's ``[lower, upper]`` rad:
    Pinocchio parametrises a continuous joint by ``(cos, sin)`` (two configuration numbers for
    one speed), every ``q`` here is one angle per joint, and PyBullet reads both the same."""
    if joint.get("type") != "continuous":
        return
    joint.set("type", "revolute")
    limit = joint.find("limit")
    if limit is None:
        limit = ET.SubElement(joint, "limit", effort="0", velocity="0")
    limit.set("lower", repr(float(lower)))
    limit.set("upper", repr(float(upper)))


def _massless_links(root: ET.Element) -> None:
    """Give every child link without an ``<inertial>`` an explicit zero one (module docstring;
    the root link is the fixed base and is left alone)."""
    children = {
        child.get("link") for joint in root.findall("joint") for child in joint.findall("child")
    }
    for link in root.findall("link"):
        if link.get("name") in children and link.find("inertial") is None:
            inertial = ET.SubElement(link, "inertial")
            ET.SubElement(inertial, "origin", xyz="0 0 0", rpy="0 0 0")
            ET.SubElement(inertial, "mass", value="0")
            zeros = dict.fromkeys(("ixx", "ixy", "ixz", "iyy", "iyz", "izz"), "0")
            ET.SubElement(inertial, "inertia", zeros)


def resolved_urdf(spec: RobotSpec, payload_kg: float = 0.0) -> Path:
    """Write :func:`urdf_xml` to a content-addressed file in the temp folder; return its path.

    The file name is a hash of the text, so concurrent processes agree on it and a file is never
    half-written when read (write to a temporary name, then rename).
    """
    xml = urdf_xml(spec, payload_kg)
    digest = hashlib.sha256(xml.encode("utf-8")).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / "gpcbf-gym-urdf"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{spec.name}_{digest}.urdf"
    if not path.is_file():
        fd, tmp_name = tempfile.mkstemp(dir=folder, suffix=".urdf.tmp")
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(xml)
        os.replace(tmp_name, path)
    return path


def pinocchio_model(spec: RobotSpec, payload_kg: float = 0.0) -> Any:
    """The Pinocchio model (``pin.Model``) of ``spec``'s arm with a payload of ``payload_kg``
    at the tool, checked against the spec: its movable joints are ``spec.joints`` in that
    order, none is continuous, and it has the tool frame. (Gravity is Pinocchio's default,
    ``-9.81`` m/s^2 along ``z``.)

    Raises:
        ValueError: a URDF Pinocchio cannot build, or one that does not match the spec.
    """
    import pinocchio as pin

    try:
        model = pin.buildModelFromXML(urdf_xml(spec, payload_kg))
    except (RuntimeError, ValueError) as error:
        raise ValueError(f"could not build a Pinocchio model from the URDF: {error}") from error
    names = tuple(model.names[1:])
    if names != spec.joints:
        raise ValueError(f"URDF movable joints must be {spec.joints}, got {names}")
    if model.nq != model.nv:
        raise ValueError(
            f"{spec.name}: continuous joints (nq {model.nq} != nv {model.nv}) are not supported"
        )
    if not model.existFrame(spec.tool_frame):
        raise ValueError(f"URDF has no frame named {spec.tool_frame!r}")
    return model
