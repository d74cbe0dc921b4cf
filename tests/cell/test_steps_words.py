"""Plan steps in words: where a part is and where it goes, as the storyboard and the viewer print them."""

from __future__ import annotations

import numpy as np
import pytest

from cell.steps import gripper_words, to_words, where_words
from planner.plan import intermediate_name, is_intermediate

LEFT = np.eye(4)
LEFT[1, 3] = 0.2          # +y of W is the robot's left
RIGHT = np.eye(4)
RIGHT[1, 3] = -0.2


@pytest.mark.parametrize("placement,X,base,where,to", [
    (None, None, None, "", ""),
    ("start", LEFT, "block", "where it started", "back to the start"),
    ("goal", None, "block", "at the assembly on block", "to the assembly on block"),
    ("goal", None, None, "on the assembly spot", "to the assembly spot"),
    ("int4", LEFT, None, "on the left spot", "to the left spot"),
    ("int4", RIGHT, None, "on the right spot", "to the right spot"),
    ("int4", None, None, "on a spot", "to a spot"),
])
def test_where_and_to_words(placement, X, base, where, to):
    assert where_words(placement, X, base) == where and to_words(placement, X, base) == to


@pytest.mark.parametrize("label, regrasp", [
    ("descend peg int14", True), ("descend peg goal", False), ("descend peg start", False),
    ("take peg handover2", False), ("descend peg interior", False),
])
def test_gripper_words_regrasp_only_at_intermediate_placements(label, regrasp):
    """Only `int<k>` placements (the planner's own names) are regrasps, not any name starting with `int`."""
    words = gripper_words("close", "peg", label)
    assert words.endswith(" (regrasp)") is regrasp, words


def test_intermediate_names_round_trip():
    """The planner's intermediate placement name is the one the plan readers recognise."""
    assert intermediate_name(7) == "int7" and is_intermediate("int7")
    assert not any(is_intermediate(n) for n in ("start", "goal", "handover3", "int", "intx", None))
