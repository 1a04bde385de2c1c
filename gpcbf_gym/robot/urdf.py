"""Locate the UR3 URDF shipped by ``example-robot-data`` and write resolved copies of it.

example-robot-data installs its files under
``<site-packages>/cmeel.prefix/share/example-robot-data`` and refers to its meshes with
``package://example-robot-data/...`` paths, which PyBullet does not resolve.
:func:`resolved_ur3_urdf` writes a copy with absolute mesh paths, optionally with an extra payload
link rigidly attached at ``tool0``, so that Pinocchio and PyBullet read the very same file.
Nothing is downloaded.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from pathlib import Path

URDF_ENV_VAR = "GPCBF_GYM_ROBOT_DATA"
"""Environment variable that overrides where the ``example-robot-data`` share folder is."""

_RELATIVE_URDF = Path("robots/ur_description/urdf/ur3_robot.urdf")
_PACKAGE_PREFIX = "package://example-robot-data/"
PAYLOAD_LINK = "payload_link"
"""Name of the link that carries an unknown payload (child of ``tool0``)."""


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
        if (candidate / _RELATIVE_URDF).is_file():
            return candidate
    raise FileNotFoundError(
        "UR3 URDF not found: install the 'example-robot-data' package "
        f"(pip install example-robot-data) or set {URDF_ENV_VAR} to its share folder; "
        f"looked for {_RELATIVE_URDF} in {len(candidates)} places"
    )


def ur3_urdf_path() -> Path:
    """Path of the unmodified UR3 URDF (``ur3_robot.urdf``) of example-robot-data."""
    return robot_data_dir() / _RELATIVE_URDF


def _payload_xml(payload_kg: float) -> str:
    # A solid sphere of 2 cm radius centred on tool0: I = 2/5 m r^2.
    inertia = 0.4 * payload_kg * 0.02**2
    return (
        f'  <link name="{PAYLOAD_LINK}">\n'
        "    <inertial>\n"
        f'      <mass value="{payload_kg!r}"/>\n'
        '      <origin rpy="0 0 0" xyz="0 0 0"/>\n'
        f'      <inertia ixx="{inertia!r}" ixy="0" ixz="0" iyy="{inertia!r}" iyz="0" '
        f'izz="{inertia!r}"/>\n'
        "    </inertial>\n"
        "  </link>\n"
        '  <joint name="tool0-payload_fixed_joint" type="fixed">\n'
        '    <parent link="tool0"/>\n'
        f'    <child link="{PAYLOAD_LINK}"/>\n'
        '    <origin rpy="0 0 0" xyz="0 0 0"/>\n'
        "  </joint>\n"
    )


def ur3_urdf_xml(payload_kg: float = 0.0) -> str:
    """UR3 URDF text with absolute mesh paths and, if ``payload_kg > 0``, a payload at ``tool0``.

    Args:
        payload_kg: point-like payload mass rigidly attached at the tool frame, kg (>= 0).
    """
    if not payload_kg >= 0.0 or not float(payload_kg) < float("inf"):
        raise ValueError(f"payload_kg must be finite and >= 0, got {payload_kg}")
    data_dir = robot_data_dir()
    xml = ur3_urdf_path().read_text(encoding="utf-8")
    xml = xml.replace(_PACKAGE_PREFIX, data_dir.as_posix() + "/")
    if payload_kg > 0.0:
        closing = xml.rfind("</robot>")
        xml = xml[:closing] + _payload_xml(float(payload_kg)) + xml[closing:]
    return xml


def resolved_ur3_urdf(payload_kg: float = 0.0) -> Path:
    """Write :func:`ur3_urdf_xml` to a content-addressed file in the temp folder; return its path.

    The file name is a hash of the text, so concurrent processes agree on it and a file is never
    half-written when read (write to a temporary name, then rename).
    """
    xml = ur3_urdf_xml(payload_kg)
    digest = hashlib.sha256(xml.encode("utf-8")).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / "gpcbf-gym-urdf"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"ur3_{digest}.urdf"
    if not path.is_file():
        fd, tmp_name = tempfile.mkstemp(dir=folder, suffix=".urdf.tmp")
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(xml)
        os.replace(tmp_name, path)
    return path
