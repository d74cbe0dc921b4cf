"""Plan steps in words: where a part is and where it goes, as the storyboard and the viewer print them."""

from __future__ import annotations

import numpy as np
import pytest

from cell.steps import to_words, where_words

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
