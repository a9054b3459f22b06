"""Splitting a fixed-base hand URDF into one URDF per finger, for faster simulation.

With its root link welded to the world, a hand's fingers are dynamically independent: the
articulated-body equations couple two branches only through the acceleration of their
common parent, and a fixed root does not accelerate. Bullet's multibody solver, however,
pays for every constraint row (a position motor, a contact) with a sweep over *all* links
of the multibody, so a 20-joint hand costs about rows x links per step. Loading the palm
and each finger as separate fixed-base multibodies at the same pose gives the same motion
at a fraction of the cost (about 2x faster stepping for the Dexmart hand).

:func:`split_urdf` cuts a URDF at the joints leaving its root link: every subtree that
contains a movable joint becomes a part whose root is a copy of the hand's root link with
its collision and visual shapes removed (so the palm exists once, in the ``palm`` part);
subtrees made only of fixed joints stay with the palm. Link and joint elements are copied
verbatim, so inertias, limits, efforts and damping are those of the original file.

Convention:
    Every part's root link has the name of the hand's root link and the same frame, so a
    part loaded at the hand's base pose puts its links where the whole hand would.
"""

from __future__ import annotations

import copy
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from .kinematics import _DTD

__all__ = ["UrdfPart", "split_urdf"]


@dataclass(frozen=True)
class UrdfPart:
    """One part of a split hand.

    Attributes:
        name: ``"palm"`` for the root part, else the name of the joint that attaches the
            part to the root link.
        urdf: the part's URDF text.
        links: names of the part's links, root first (the root is shared by every part,
            only the palm part gives it shapes).
        joints: names of the part's joints, in document order.
    """

    name: str
    urdf: str
    links: tuple[str, ...]
    joints: tuple[str, ...]


def split_urdf(text: str | bytes) -> list[UrdfPart]:
    """Split a URDF at its root link into a palm part and one part per movable subtree.

    Args:
        text: the URDF document.

    Returns:
        The parts, the palm first, then the subtrees in the document order of their
        attaching joints.

    Raises:
        ValueError: a DOCTYPE or ENTITY declaration (refused, as by
            :func:`hand_models.kinematics.parse_urdf`), a malformed document, or not
            exactly one root link.
    """
    data = text.encode() if isinstance(text, str) else bytes(text)
    if _DTD.search(data):
        raise ValueError("malformed URDF: DOCTYPE/ENTITY declarations are not accepted")
    try:
        robot = ET.fromstring(data)
    except ET.ParseError as exc:
        raise ValueError(f"malformed URDF: {exc}") from None
    links = {e.get("name"): e for e in robot.findall("link")}
    joints = robot.findall("joint")
    children: dict[str, list[ET.Element]] = {}
    child_links = set()
    for j in joints:
        parent, child = j.find("parent"), j.find("child")
        if parent is None or child is None:
            raise ValueError(f"malformed URDF: joint {j.get('name')!r} lacks a parent or child")
        children.setdefault(parent.get("link"), []).append(j)
        child_links.add(child.get("link"))
    roots = [n for n in links if n not in child_links]
    if len(roots) != 1:
        raise ValueError(f"malformed URDF: expected one root link, found {roots}")
    root = roots[0]

    def subtree(j: ET.Element) -> list[ET.Element]:
        out = [j]
        for k in children.get(j.find("child").get("link"), []):
            out.extend(subtree(k))
        return out

    order = {id(j): i for i, j in enumerate(joints)}
    palm_joints: list[ET.Element] = []
    parts: list[tuple[str, list[ET.Element]]] = []
    for j in children.get(root, []):
        sub = sorted(subtree(j), key=lambda e: order[id(e)])
        if all(e.get("type") == "fixed" for e in sub):
            palm_joints.extend(sub)
        else:
            parts.append((j.get("name"), sub))
    bare_root = copy.deepcopy(links[root])
    for tag in ("collision", "visual"):
        for e in bare_root.findall(tag):
            bare_root.remove(e)
    out = [_part("palm", robot, links[root], sorted(palm_joints, key=lambda e: order[id(e)]),
                 links)]
    out.extend(_part(name, robot, bare_root, sub, links) for name, sub in parts)
    return out


def _part(name: str, robot: ET.Element, root: ET.Element, joints: list[ET.Element],
          links: dict[str, ET.Element]) -> UrdfPart:
    doc = ET.Element("robot", {"name": f"{robot.get('name', 'hand')}__{name}"})
    for m in robot.findall("material"):
        doc.append(copy.deepcopy(m))
    doc.append(copy.deepcopy(root))
    names = [root.get("name")]
    for j in joints:
        child = j.find("child").get("link")
        doc.append(copy.deepcopy(links[child]))
        names.append(child)
    for j in joints:
        doc.append(copy.deepcopy(j))
    return UrdfPart(name=name, urdf=ET.tostring(doc, encoding="unicode"), links=tuple(names),
                    joints=tuple(j.get("name") for j in joints))
