"""Plan steps in plain words, shared by the storyboard, the viewer and the timing plot.

A step is one motion segment of the plan (its `kind` is any planner step kind: transit, approach, lift, carry,
descend, insert, retract, or a kind added later) or a gripper action. Placements are the planner's names: `start`,
`goal`, and `int<N>` for an intermediate placement used to regrasp; a spot's side is where the part lies as seen
from the robot (+y of W is the robot's left).
"""

from __future__ import annotations

import re

import numpy as np

from planner.plan import INTERMEDIATE_NAME, is_intermediate

_PLACEMENT = re.compile(rf"\b(start|goal|{INTERMEDIATE_NAME})\s*$")


def placement_of(label: str) -> str | None:
    """The placement a segment label ends with (`start`, `goal`, `int14`), or None."""
    m = _PLACEMENT.search(label or "")
    return m.group(1) if m else None


def side_of(X_WP: np.ndarray | None) -> str:
    """`left` or `right` spot on the table, from the part's y in the robot base frame."""
    if X_WP is None:
        return ""
    return "left" if float(np.asarray(X_WP)[1, 3]) > 0 else "right"


_WHERE = {"start": "where it started", "goal_on": "at the assembly on {base}", "goal": "on the assembly spot",
          "side": "on the {side} spot", "spot": "on a spot"}
_TO = {"start": "back to the start", "goal_on": "to the assembly on {base}", "goal": "to the assembly spot",
       "side": "to the {side} spot", "spot": "to a spot"}


def _place_phrase(words: dict[str, str], placement: str | None, X_WP: np.ndarray | None, base: str | None) -> str:
    """A placement in the words of one table (`_WHERE` or `_TO`); '' when unknown."""
    if placement is None:
        return ""
    if placement == "start":
        return words["start"]
    if placement == "goal":
        return words["goal_on"].format(base=base) if base else words["goal"]
    side = side_of(X_WP)
    return words["side"].format(side=side) if side else words["spot"]


def where_words(placement: str | None, X_WP: np.ndarray | None = None, base: str | None = None) -> str:
    """`at the start`, `on the left spot`, `at the assembly (on block)`; '' when unknown."""
    return _place_phrase(_WHERE, placement, X_WP, base)


def to_words(placement: str | None, X_WP: np.ndarray | None = None, base: str | None = None) -> str:
    """`to the left spot`, `to the assembly on block`, `back to the start`; '' when unknown."""
    return _place_phrase(_TO, placement, X_WP, base)


def segment_words(kind: str, part: str | None, label: str = "", X_WP: np.ndarray | None = None,
                  base: str | None = None, regrasp: bool = False) -> str:
    """A motion segment in words, e.g. `carry peg to the left spot` or `insert peg into block`."""
    where = where_words(placement_of(label), X_WP, base if part != base else None)
    thing = part or "nothing"
    words = {
        "transit": f"move to {thing}" if part else "move back to rest",
        "approach": f"reach for {thing}",
        "lift": f"lift {thing}",
        "carry": f"carry {thing} {to_words(placement_of(label), X_WP, base if part != base else None)}".rstrip(),
        "descend": f"put {thing} down" + (f" {where}" if where else ""),
        "insert": f"insert {thing}" + (f" into {base}" if base and base != part else ""),
        "retract": f"pull the hand back from {thing}" if part else "pull the hand back",
        "take": f"take {thing} from the other hand",
        "give": f"let go of {thing} and back off",
    }.get(kind, f"{kind.replace('_', ' ')} {thing}".strip())
    if regrasp and kind in ("descend", "carry"):
        words += " to regrasp"
    return words


def gripper_words(command: str, part: str | None, label: str = "", X_WP: np.ndarray | None = None,
                  base: str | None = None, handover: bool = False) -> str:
    """A gripper action in words: `grasp peg on the left spot (regrasp)`, `release block at the assembly`."""
    placement = placement_of(label)
    where = where_words(placement, X_WP, base if part != base else None)
    regrasp = is_intermediate(placement)
    if handover:
        return f"{'take' if command == 'close' else 'let go of'} {part} at the hand-over"
    if command == "close":
        text = f"grasp {part}" + (f" {where}" if where else "")
        return text + (" (regrasp)" if regrasp else "")
    text = f"release {part}" + (f" {where}" if where else "")
    return text + (" for a regrasp" if regrasp else "")
