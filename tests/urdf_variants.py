"""Broken variants of the two-link URDF, shared by ``test_urdf.py`` and ``test_cli.py``.

Each variant is the shipped ``robots/two_link/two_link.urdf`` with one edit, and the text the
one-line error must contain (the link or joint, and the fix).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
TWO_LINK_URDF = REPO_ROOT / "robots" / "two_link" / "two_link.urdf"
_LIMIT = '<limit lower="-3.141592653589793" upper="3.141592653589793" effort="20" velocity="10"/>'


@dataclass(frozen=True)
class Variant:
    """One broken URDF.

    Attributes:
        old: Text of the shipped URDF to replace (its first occurrence after ``after``; every
            match of the regular expression ``old`` if ``regex``).
        new: The replacement.
        match: Regex the error message must match (the element named and the fix).
        after: Replace only after the first occurrence of this text (e.g. a joint's name).
        regex: ``old`` is a regular expression (DOTALL), replaced everywhere.
    """

    old: str
    new: str
    match: str
    after: str = ""
    regex: bool = False

    def text(self) -> str:
        """The URDF text of this variant."""
        base = TWO_LINK_URDF.read_text(encoding="utf-8")
        if self.regex:
            edited, count = re.subn(self.old, self.new, base, flags=re.DOTALL)
            assert count, self.old
            return edited
        head, sep, tail = base.partition(self.after) if self.after else ("", "", base)
        assert self.old in tail, self.old
        return head + sep + tail.replace(self.old, self.new, 1)

    def write(self, folder: Path, name: str) -> Path:
        """Write the variant as ``folder/name.urdf`` and return its path."""
        path = folder / f"{name}.urdf"
        path.write_text(self.text(), encoding="utf-8")
        return path


_J2 = 'name="joint2"'
VARIANTS: dict[str, Variant] = {
    "truncated-xml": Variant(
        "</robot>", "</robo", r"not well-formed XML \(.*line \d+, column \d+\): fix the file"
    ),
    "mismatched-tag": Variant(
        '<robot name="two_link">', '<robt name="two_link">', r"not well-formed XML \(mismatched"
    ),
    "not-a-robot": Variant(
        r'<robot name="two_link">(.*)</robot>',
        r'<model name="two_link">\1</model>',
        r"root element is <model>, expected <robot name=\.\.\.>",
        regex=True,
    ),
    "no-robot-name": Variant('<robot name="two_link">', "<robot>", r"no 'name' attribute"),
    "duplicate-link": Variant(
        '<link name="tool">', '<link name="link1">', r"link 'link1' is defined twice"
    ),
    "unknown-parent": Variant(
        '<parent link="link1"/>',
        '<parent link="linkX"/>',
        r"joint 'joint2' names parent link 'linkX', which is not defined: add <link",
    ),
    "no-child": Variant(
        '<child link="link2"/>', "", r"joint 'joint2' has no <child link=\.\.\.>: add it"
    ),
    "two-roots": Variant(
        '<child link="tool"/>',
        '<child link="link1"/>',
        r"link 'link1' is the child of two joints \('joint1' and 'tool_joint'\)",
    ),
    "unknown-type": Variant(
        'type="revolute"', 'type="hinge"', r"joint 'joint2' has type 'hinge'; a URDF joint", _J2
    ),
    "continuous": Variant(
        'type="revolute"',
        'type="continuous"',
        r"joint 'joint2' is 'continuous', but only revolute and prismatic joints can be active"
        r".*make it a limited 'revolute' joint, or lock it",
        _J2,
    ),
    "floating": Variant(
        'type="revolute"', 'type="floating"', r"joint 'joint2' is 'floating', but only", _J2
    ),
    "no-limit": Variant(_LIMIT, "", r"revolute joint 'joint2' has no <limit>: add <limit", _J2),
    "no-effort": Variant('effort="20" ', "", r"<limit> of joint 'joint2' has no 'effort'", _J2),
    "lower-above-upper": Variant(
        'lower="-3.141592653589793"',
        'lower="4"',
        r"joint 'joint2' has lower limit 4.0 > upper limit 3.14\d*: swap them",
        _J2,
    ),
    "zero-axis": Variant(
        '<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>', r"joint 'joint2' has an axis that", _J2
    ),
    "no-inertia": Variant(
        '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>',
        "",
        r"<inertial> of link 'link2' has no <inertia .*add it \(all zeros for a point mass\)",
        'name="link2"',
    ),
    "no-mass": Variant(
        '<mass value="1.0"/>', "", r"<inertial> of link 'link2' has no <mass value=\.\.\.>"
    ),
    "mass-not-a-number": Variant(
        '<mass value="1.0"/>',
        '<mass value="abc"/>',
        r"link 'link2' has mass value='abc', which is not a number",
    ),
    "negative-mass": Variant(
        '<mass value="1.0"/>', '<mass value="-1"/>', r"link 'link2' has mass -1.0 kg: a mass must"
    ),
    "zero-mass": Variant(
        '<mass value="1.0"/>',
        '<mass value="0"/>',
        r"joint 'joint2' moves no mass: its child link 'link2' .*add <inertial> with <mass> and "
        r"<inertia> to link 'link2'",
    ),
    "no-inertials": Variant(
        r"<inertial>.*?</inertial>",
        "",
        r"joint 'joint1' moves no mass: its child link 'link1'",
        regex=True,
    ),
    "indefinite-inertia": Variant(
        'iyy="0" iyz="0" izz="0"',
        'iyy="1" iyz="0" izz="-1"',
        r"link 'link2' has an inertia matrix that is not positive semi-definite .*"
        r"ixx, iyy, izz >= 0",
        'name="link2"',
    ),
    "missing-mesh": Variant(
        '<sphere radius="0.03"/>',
        '<mesh filename="meshes/tool.stl"/>',
        r"link 'tool' has a visual mesh 'meshes/tool.stl' that is not a file \(looked for .*"
        r"meshes/tool.stl\): fix the path or add the mesh file",
    ),
    "missing-package-mesh": Variant(
        '<sphere radius="0.03"/>',
        '<mesh filename="package://two_link/meshes/tool.stl"/>',
        r"visual mesh 'package://two_link/meshes/tool.stl' that is not a file",
    ),
}


def write_variant(folder: Path, name: str) -> Path:
    """Write the named variant into ``folder`` and return its path."""
    return VARIANTS[name].write(folder, name)
