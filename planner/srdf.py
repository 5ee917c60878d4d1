"""SRDF files: the ``<disable_collisions>`` pairs a collision model skips, read and written.

An SRDF (MoveIt's Semantic Robot Description Format) lists link pairs whose collisions are not
checked, each with a reason (``Adjacent``, ``Default``, ``Always``, ``Never``, ``User``).
:func:`read_srdf` reads and checks them (``Robot`` calls it when it is given an SRDF, so this
module stays light: it imports nothing heavy); :func:`write_srdf` writes a file that
``pin.removeCollisionPairs`` and MoveIt read. :func:`planner.collision.disabled_pairs`
computes the pairs for a robot without one.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

from planner.errors import RobotError

__all__ = ["DisabledPair", "REASONS", "read_srdf", "srdf_text", "write_srdf", "quoteattr"]

#: SRDF ``reason`` values that planner.collision.disabled_pairs gives, in the order its tests run.
REASONS = ("Adjacent", "Default", "Always", "Never")


class DisabledPair(NamedTuple):
    """A link pair whose collisions are not checked, with the SRDF reason (``"Adjacent"``, ...)."""

    link_a: str
    link_b: str
    reason: str


def read_srdf(path: str | os.PathLike, links: Iterable[str], strict: bool = True) -> list[DisabledPair]:
    """Read the ``<disable_collisions>`` entries of an SRDF file, checking the link names.

    Args:
        path: the SRDF file.
        links: the robot's link names.
        strict: raise on an entry naming a link the robot does not have; else skip it (an SRDF
            written for a larger robot, as example-robot-data's ``talos_arm`` uses Talos's).

    Returns:
        The disabled pairs (reason ``""`` when the file gives none).

    Raises:
        RobotError: the file is missing, is not XML with a ``<robot>`` root, an entry lacks
            ``link1``/``link2``, or (``strict``) names a link the robot does not have.
    """
    import xml.etree.ElementTree as ET

    path = Path(path)
    if not path.is_file():
        raise RobotError(f"SRDF file {str(path)!r} does not exist")
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as err:
        raise RobotError(f"cannot read SRDF {str(path)!r}: {err}") from err
    if root.tag != "robot":
        raise RobotError(f"SRDF {str(path)!r} has root element <{root.tag}>; expected <robot>")
    known = set(links)
    pairs = []
    for i, entry in enumerate(root.iter("disable_collisions")):
        a, b = entry.get("link1"), entry.get("link2")
        if not a or not b:
            raise RobotError(f"SRDF {str(path)!r}: <disable_collisions> #{i} needs link1 and link2 attributes")
        unknown = [name for name in (a, b) if name not in known]
        if unknown and strict:
            raise RobotError(
                f"SRDF {str(path)!r}: <disable_collisions> #{i} names link {unknown[0]!r}, which the URDF does not have"
            )
        if not unknown:
            pairs.append(DisabledPair(a, b, entry.get("reason") or ""))
    return pairs


def quoteattr(value: str) -> str:
    """``value`` as a double-quoted XML attribute (``xml.sax.saxutils.quoteattr`` imports urllib: slow)."""
    for raw, escaped in (("&", "&amp;"), ("<", "&lt;"), (">", "&gt;"), ('"', "&quot;"), ("\n", "&#10;")):
        value = value.replace(raw, escaped)
    return f'"{value}"'


def srdf_text(robot_name: str, pairs: Iterable[Sequence[str]], comment: str = "") -> str:
    """SRDF XML text with one ``<disable_collisions link1 link2 reason>`` per pair."""
    lines = ['<?xml version="1.0" ?>']
    if comment:
        lines.append("<!-- " + comment.replace("--", "- -") + " -->")
    lines.append(f"<robot name={quoteattr(robot_name)}>")
    for pair in pairs:
        a, b = pair[0], pair[1]
        reason = pair[2] if len(pair) > 2 else ""
        attrs = f"link1={quoteattr(a)} link2={quoteattr(b)}" + (f" reason={quoteattr(reason)}" if reason else "")
        lines.append(f"    <disable_collisions {attrs} />")
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def write_srdf(path: str | os.PathLike, robot_name: str, pairs: Iterable[Sequence[str]], comment: str = "") -> Path:
    """Write an SRDF holding the disabled pairs (``(link_a, link_b[, reason])``), atomically.

    ``pin.removeCollisionPairs`` and MoveIt read it.

    Returns:
        The path written.
    """
    from planner.io import atomic_write

    text = srdf_text(robot_name, pairs, comment)
    atomic_write(path, lambda f: f.write(text.encode("utf-8")), what="SRDF file")
    return Path(path)
