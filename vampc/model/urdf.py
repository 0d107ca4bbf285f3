"""URDF checks in Python before Pinocchio parses the file, and a Pinocchio parse that stays quiet.

Pinocchio reads a URDF through urdfdom (C++), which prints its own lines on the process's
stderr, accepts files it could not fully read (a ``<mass value="abc"/>`` drops the link's
inertia with a printed error and no exception), and builds models that only fail later (a
moving chain without mass gives a singular mass matrix: "the state became non-finite").
:func:`validate_urdf` reads the file with `yourdfpy <https://github.com/clemense/yourdfpy>`_
first and raises one :class:`~vampc.errors.RobotModelError` naming the file, the link or
joint, and the fix, for:

- XML that is not well-formed, or a root element that is not ``<robot name=...>``;
- unnamed or duplicate links and joints, a joint without ``<parent>``/``<child>`` or naming an
  unknown link, a link that is the child of two joints, no root link or several;
- a joint type outside the URDF's (revolute, continuous, prismatic, fixed, floating, planar); a
  revolute or prismatic joint without ``<limit effort velocity>``, or with lower > upper; a zero
  or non-finite axis;
- an active (not locked) joint that is not revolute or prismatic (:class:`RobotModel` supports
  1-DoF joints only; a continuous joint has two coordinates in Pinocchio);
- an ``<inertial>`` without ``<mass value>``, a negative or non-finite mass, an inertia matrix
  that is not finite, symmetric and positive semi-definite (point masses, inertia 0, are fine);
- an active joint whose child link and its descendants carry no mass (a chain that moves nothing);
- a visual ``<mesh filename>`` that resolves to no file (``package://`` URIs against the package
  folders, relative names against the URDF's folder).

:func:`build_model_quietly` then runs ``pinocchio.buildModelFromUrdf`` with the process's file
descriptor 2 redirected to a temporary file, so that urdfdom never prints: what it printed
becomes the message of the error raised (and an "Error" line fails even a parse that returned a
model).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from vampc.errors import RobotModelError

__all__ = [
    "ACTIVE_JOINT_TYPES",
    "URDF_JOINT_TYPES",
    "build_model_quietly",
    "resolve_mesh_path",
    "validate_urdf",
]

#: Joint types of the URDF specification.
URDF_JOINT_TYPES: tuple[str, ...] = (
    "revolute",
    "continuous",
    "prismatic",
    "fixed",
    "floating",
    "planar",
)
#: Joint types a :class:`~vampc.model.robot.RobotModel` can actuate (1-DoF, nq == nv == 1).
ACTIVE_JOINT_TYPES: tuple[str, ...] = ("revolute", "prismatic")

# Relative tolerance of the inertia checks (symmetry, smallest eigenvalue), of the largest entry.
_INERTIA_RTOL = 1e-9
# Longest urdfdom text kept in a one-line message, characters.
_MAX_PRINTED_CHARS = 400


def _error(path: Path, message: str, argument: str = "urdf_path") -> RobotModelError:
    return RobotModelError(message, source=path, argument=argument)


def resolve_mesh_path(filename: str, urdf_path: Path, package_dirs: Sequence[str | Path]) -> Path:
    """The file a URDF mesh ``filename`` names, as Pinocchio's ``buildGeomFromUrdf`` finds it.

    ``package://PKG/rest`` is looked up as ``DIR/PKG/rest`` in each of ``package_dirs``, then
    in the URDF's folder and its parents; ``file://`` and absolute names are taken as they are;
    other names are relative to the URDF's folder.

    Args:
        filename: The ``<mesh filename>`` attribute.
        urdf_path: The URDF file.
        package_dirs: Folders against which ``package://`` URIs resolve.

    Returns:
        The first existing candidate, or the first candidate if none exists.
    """
    if filename.startswith("package://"):
        rest = filename.removeprefix("package://")
        folders = [Path(d) for d in package_dirs] + [urdf_path.parent, *urdf_path.parent.parents]
        candidates = [folder / rest for folder in folders]
    elif filename.startswith("file://"):
        candidates = [Path(filename.removeprefix("file://"))]
    else:
        name = Path(filename)
        candidates = [name if name.is_absolute() else urdf_path.parent / name]
    return next((c for c in candidates if c.is_file()), candidates[0])


def _parse_xml(path: Path, data: bytes) -> ET.Element:
    """The root ``<robot>`` element, or a RobotModelError for XML that is not well-formed."""
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        line, column = e.position
        reason = str(e).split(":", 1)[0]
        raise _error(
            path,
            f"the URDF is not well-formed XML ({reason} at line {line}, column {column + 1}): "
            "fix the file",
        ) from e
    if root.tag != "robot":
        raise _error(path, f"the URDF's root element is <{root.tag}>, expected <robot name=...>")
    if not root.get("name"):
        raise _error(path, "the <robot> element has no 'name' attribute: add one")
    return root


def _check_structure(path: Path, root: ET.Element) -> dict[str, ET.Element]:
    """Names, parents and children of the links and joints (what urdfdom's tree builder needs).

    Returns:
        The joints by name.
    """
    links: set[str] = set()
    for link_element in root.findall("link"):
        name = link_element.get("name")
        if not name:
            raise _error(path, "a <link> has no 'name' attribute: name every link")
        if name in links:
            raise _error(path, f"link '{name}' is defined twice: link names must be unique")
        links.add(name)
    joints: dict[str, ET.Element] = {}
    child_of: dict[str, str] = {}
    for joint in root.findall("joint"):
        name = joint.get("name")
        if not name:
            raise _error(path, "a <joint> has no 'name' attribute: name every joint")
        if name in joints:
            raise _error(path, f"joint '{name}' is defined twice: joint names must be unique")
        joints[name] = joint
        kind = joint.get("type")
        if kind not in URDF_JOINT_TYPES:
            raise _error(
                path,
                f"joint '{name}' has type {kind!r}; a URDF joint type is one of "
                f"{', '.join(URDF_JOINT_TYPES)}",
            )
        ends: dict[str, str] = {}
        for end in ("parent", "child"):
            element = joint.find(end)
            link_name = element.get("link") if element is not None else None
            if not link_name:
                raise _error(path, f"joint '{name}' has no <{end} link=...>: add it")
            if link_name not in links:
                raise _error(
                    path,
                    f"joint '{name}' names {end} link '{link_name}', which is not defined: add "
                    f'<link name="{link_name}"/> or fix the name',
                )
            ends[end] = link_name
        if ends["child"] in child_of:
            raise _error(
                path,
                f"link '{ends['child']}' is the child of two joints ('{child_of[ends['child']]}' "
                f"and '{name}'): a URDF is a tree",
            )
        child_of[ends["child"]] = name
    roots = sorted(links - set(child_of))
    if len(roots) != 1:
        what = "no root link (the joints form a loop)" if not roots else f"roots {roots}"
        raise _error(path, f"the links must form one tree with one root link, found {what}")
    return joints


def _finite_vector(text: str | None, default: str) -> np.ndarray | None:
    try:
        values = np.array([float(x) for x in (text if text is not None else default).split()])
    except ValueError:
        return None
    return values if values.shape == (3,) and np.all(np.isfinite(values)) else None


def _check_joints(
    path: Path, joints: dict[str, ET.Element], active_joints: Sequence[str] | None
) -> list[str]:
    """Limits and axes of the joints, and the types of the active ones.

    Returns:
        The names of the active joints (moving, not locked).
    """
    active: list[str] = []
    for name, joint in joints.items():
        kind = str(joint.get("type"))
        if kind in ("revolute", "prismatic", "continuous"):
            axis = joint.find("axis")
            xyz = _finite_vector(axis.get("xyz") if axis is not None else None, "1 0 0")
            if xyz is None or float(np.linalg.norm(xyz)) < 1e-12:
                raise _error(
                    path, f"joint '{name}' has an axis that is not 3 finite non-zero numbers"
                )
        limit = joint.find("limit")
        if kind in ("revolute", "prismatic") and limit is None:
            raise _error(
                path,
                f"{kind} joint '{name}' has no <limit>: add <limit lower=... upper=... "
                "effort=... velocity=...>",
            )
        if limit is not None:
            values: dict[str, float] = {}
            for attribute in ("effort", "velocity", "lower", "upper"):
                text = limit.get(attribute)
                if text is None:
                    if attribute in ("effort", "velocity"):
                        raise _error(
                            path, f"the <limit> of joint '{name}' has no '{attribute}': add it"
                        )
                    continue
                try:
                    values[attribute] = float(text)
                except ValueError as e:
                    raise _error(
                        path,
                        f"the <limit> of joint '{name}' has {attribute}={text!r}, not a number",
                    ) from e
                if math.isnan(values[attribute]):
                    raise _error(path, f"the <limit> of joint '{name}' has {attribute} = NaN")
            if values.get("lower", -math.inf) > values.get("upper", math.inf):
                raise _error(
                    path,
                    f"joint '{name}' has lower limit {values['lower']} > upper limit "
                    f"{values['upper']}: swap them",
                )
        moving = kind != "fixed"
        if active_joints is not None:
            moving = moving and name in active_joints
        if not moving:
            continue
        if kind not in ACTIVE_JOINT_TYPES:
            raise _error(
                path,
                f"joint '{name}' is '{kind}', but only revolute and prismatic joints can be active "
                "(one coordinate each): make it a limited 'revolute' joint, or lock it by leaving "
                "it out of robot.active_joints",
                argument="active_joints" if active_joints is not None else "urdf_path",
            )
        active.append(name)
    return active


def _check_inertial_elements(path: Path, root: ET.Element) -> None:
    """Every ``<inertial>`` has ``<mass value>`` and ``<inertia>`` with its six numbers.

    (yourdfpy would take a missing ``ixx`` as 1 and a missing mass value as 0; urdfdom drops
    the whole inertial with a printed error.)
    """
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is None:
            continue
        name = link.get("name")
        mass = inertial.find("mass")
        if mass is None or mass.get("value") is None:
            raise _error(path, f"the <inertial> of link '{name}' has no <mass value=...>: add it")
        inertia = inertial.find("inertia")
        if inertia is None:
            raise _error(
                path,
                f"the <inertial> of link '{name}' has no <inertia ixx=... iyy=... izz=...>: "
                "add it (all zeros for a point mass)",
            )
        attributes = {"mass value": mass.get("value")} | {
            k: inertia.get(k) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
        }
        for attribute, text in attributes.items():
            if text is None:
                raise _error(path, f"the <inertia> of link '{name}' has no '{attribute}': add it")
            try:
                float(text)
            except ValueError as e:
                raise _error(
                    path, f"link '{name}' has {attribute}={text!r}, which is not a number"
                ) from e


def _check_inertials(path: Path, robot: Any) -> dict[str, float]:
    """Masses and inertias of the links (yourdfpy's model). Returns the mass per link, kg."""
    masses: dict[str, float] = {}
    for link in robot.links:
        inertial = link.inertial
        if inertial is None:
            masses[link.name] = 0.0
            continue
        mass = inertial.mass
        if not (mass is not None and math.isfinite(mass) and mass >= 0.0):
            raise _error(
                path,
                f"link '{link.name}' has mass {mass} kg: a mass must be finite and >= 0 (give "
                "the link's real mass)",
            )
        inertia = np.asarray(inertial.inertia, dtype=np.float64)
        if not np.all(np.isfinite(inertia)):
            raise _error(path, f"link '{link.name}' has a non-finite inertia: {inertia.tolist()}")
        scale = max(float(np.max(np.abs(inertia))), 1e-300)
        eigenvalues = np.linalg.eigvalsh(inertia)
        if eigenvalues[0] < -_INERTIA_RTOL * scale:
            raise _error(
                path,
                f"link '{link.name}' has an inertia matrix that is not positive semi-definite "
                f"(eigenvalues {np.array2string(eigenvalues, precision=4)} kg m^2): give ixx, "
                "iyy, izz >= 0 and products of inertia that a real body can have",
            )
        masses[link.name] = float(mass)
    return masses


def _check_moving_mass(
    path: Path,
    joints: dict[str, ET.Element],
    active: Sequence[str],
    masses: dict[str, float],
) -> None:
    """Every active joint moves some mass: its child link or one of that link's descendants."""
    children: dict[str, list[str]] = {}
    for joint in joints.values():
        parent_element, child_element = joint.find("parent"), joint.find("child")
        assert parent_element is not None and child_element is not None  # _check_structure
        children.setdefault(str(parent_element.get("link")), []).append(
            str(child_element.get("link"))
        )
    for name in active:
        element = joints[name].find("child")
        assert element is not None
        child = str(element.get("link"))
        stack, total = [child], 0.0
        while stack:
            below = stack.pop()
            total += masses.get(below, 0.0)
            stack.extend(children.get(below, []))
        if total <= 0.0:
            raise _error(
                path,
                f"joint '{name}' moves no mass: its child link '{child}' and the links below it "
                "have no <inertial> with a mass > 0 (the mass matrix would be singular): add "
                f"<inertial> with <mass> and <inertia> to link '{child}'",
            )


def _check_meshes(path: Path, robot: Any, package_dirs: Sequence[str | Path]) -> None:
    """Every visual mesh file exists (the viewer and the figures load them)."""
    for link in robot.links:
        for visual in link.visuals:
            mesh = visual.geometry.mesh if visual.geometry is not None else None
            if mesh is None or not mesh.filename:
                continue
            resolved = resolve_mesh_path(str(mesh.filename), path, package_dirs)
            if not resolved.is_file():
                raise _error(
                    path,
                    f"link '{link.name}' has a visual mesh '{mesh.filename}' that is not a file "
                    f"(looked for {resolved}): fix the path or add the mesh file",
                )


def validate_urdf(
    urdf_path: str | Path,
    *,
    active_joints: Sequence[str] | None = None,
    package_dirs: Sequence[str | Path] = (),
) -> None:
    """Check a URDF in Python (with yourdfpy) before Pinocchio sees it (see the module docstring).

    Args:
        urdf_path: The URDF file.
        active_joints: The joints the model keeps (the others are locked); None: every joint
            that is not fixed.
        package_dirs: Folders against which ``package://`` mesh URIs resolve.

    Raises:
        RobotModelError: For the first problem found, naming the file, the link or joint and the
            fix; ``argument`` is ``"urdf_path"`` (or ``"active_joints"`` for an active joint of
            an unsupported type that ``active_joints`` named).
    """
    import yourdfpy

    path = Path(urdf_path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise _error(path, f"cannot read the URDF: {e.strerror or e}") from e
    root = _parse_xml(path, data)
    joints = _check_structure(path, root)
    active = _check_joints(path, joints, active_joints)
    _check_inertial_elements(path, root)
    try:
        robot = yourdfpy.URDF.load(
            io.BytesIO(data), build_scene_graph=False, load_meshes=False
        ).robot
    except Exception as e:  # yourdfpy raises ValueError/AttributeError/... on bad values
        raise _error(path, f"the URDF does not parse: {type(e).__name__}: {e}") from e
    masses = _check_inertials(path, robot)
    _check_moving_mass(path, joints, active, masses)
    _check_meshes(path, robot, package_dirs)


@contextlib.contextmanager
def _captured_stderr_fd() -> Iterator[io.StringIO]:
    """Redirect the process's file descriptor 2 into a temporary file for the ``with`` block.

    Yields a buffer that holds, after the block, what was written to fd 2 (by C++ code too).
    Without a usable fd 2 (an embedded interpreter), nothing is redirected.
    """
    captured = io.StringIO()
    try:
        saved = os.dup(2)
    except OSError:
        yield captured
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        sys.stderr.flush()
        os.dup2(tmp.fileno(), 2)
        try:
            yield captured
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            captured.write(tmp.read().decode("utf-8", errors="replace"))


def _one_line(text: str) -> str:
    """urdfdom's printed lines as one line: the "Error:" texts, without its source locations."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    kept = [ln.removeprefix("Error:").strip() for ln in lines if not ln.startswith("at line ")]
    joined = "; ".join(kept)
    if len(joined) > _MAX_PRINTED_CHARS:
        joined = joined[: _MAX_PRINTED_CHARS - 3] + "..."
    return joined


def build_model_quietly(urdf_path: str | Path) -> pin.Model:
    """``pinocchio.buildModelFromUrdf`` with urdfdom's printed output turned into the error.

    Args:
        urdf_path: The URDF file (run :func:`validate_urdf` first for the precise messages).

    Returns:
        The Pinocchio model.

    Raises:
        RobotModelError: If Pinocchio raises, or urdfdom printed an "Error" (it may drop an
            element it could not read and still return a model); the message holds what it
            printed, on one line.
    """
    path = Path(urdf_path)
    with _captured_stderr_fd() as printed:
        try:
            model = pin.buildModelFromUrdf(str(path))
        except Exception as e:  # Pinocchio raises ValueError / RuntimeError
            failure: Exception | None = e
        else:
            failure = None
    text = _one_line(printed.getvalue())
    if failure is not None:
        detail = f" ({text})" if text else ""
        raise _error(path, f"cannot parse URDF: {failure}{detail}") from failure
    if "Error" in printed.getvalue():
        raise _error(path, f"cannot parse URDF: urdfdom reported: {text}")
    return model
