"""A marker decoder for glare: glare-hit cells are unknown, the known cells must match one id exactly (pixels).

A specular highlight lights up a few cells of a marker: black cells under it read grey or white, so OpenCV's
decoder rejects the marker (or, rarely, reads another id). Glare only brightens. Here a cell is unknown when it
reads neither clearly dark nor clearly bright, when it holds saturated pixels while the marker's white is below
saturation, or when it reads bright next to such a cell (a lit black cell on the highlight's flank). A candidate
square is accepted as id k only when: it has an unknown cell (others are OpenCV's to judge); every known border cell
is dark and every known quiet-zone cell bright; at least `min_known_bits` data bits are known; they match id k in one
rotation exactly; k is one of the ids asked for; and no other id or rotation of the whole dictionary comes within
one bit of the known bits. Candidates are the squares OpenCV's detector found and rejected.
"""

from __future__ import annotations

import cv2
import numpy as np

SATURATED = 250     # grey level (uint8) at and above which a pixel is glare
_CELL_PX = 8        # cell size of the rectified marker
_MARGIN = 0.3       # cell fraction left out on each side when averaging a cell


def _otsu(values: np.ndarray) -> float:
    """Threshold between the two classes of `values` with the largest between-class variance."""
    v = np.sort(values)
    best, thr = -1.0, float(v.mean())
    for i in range(1, len(v)):
        a, b = v[:i], v[i:]
        score = len(a) * len(b) * (a.mean() - b.mean()) ** 2
        if score > best:
            best, thr = score, 0.5 * (v[i - 1] + v[i])
    return thr


class GlareDecoder:
    """Decodes candidate squares of one dictionary with glare-hit cells treated as unknown."""

    def __init__(self, dictionary: cv2.aruco.Dictionary, quiet_cells: float, min_known_bits: int = 10) -> None:
        self.n = int(dictionary.markerSize)
        n_ids = int(dictionary.bytesList.shape[0])
        bits = [cv2.aruco.generateImageMarker(dictionary, i, self.n + 2, borderBits=1)[1:-1, 1:-1] > 127
                for i in range(n_ids)]
        # codes[id, k]: the data bits (white = True) as sampled when the square is seen rotated k quarter turns
        self.codes = np.array([[np.rot90(b, k).ravel() for k in range(4)] for b in bits])
        self.use_ring = quiet_cells >= 0.9
        self.min_known_bits = int(min_known_bits)

    def decode(self, gray: np.ndarray, quad_px: np.ndarray, allowed_ids: set[int]) -> tuple[int, np.ndarray] | None:
        """(id, corners TL TR BR BL) of the candidate square quad_px (4, 2), or None unless it passes every check."""
        n, p = self.n, _CELL_PX
        g = n + 4                                    # quiet-zone ring, border, data, border, ring
        dst = np.float32([[p, p], [(g - 1) * p, p], [(g - 1) * p, (g - 1) * p], [p, (g - 1) * p]])
        H = cv2.getPerspectiveTransform(np.float32(quad_px), dst)
        img = cv2.warpPerspective(gray, H, (g * p, g * p), flags=cv2.INTER_LINEAR).astype(np.float32)
        m = int(round(_MARGIN * p))
        vals = img.reshape(g, p, g, p)[:, m:p - m, :, m:p - m].mean(axis=(1, 3))
        saturated = (img.reshape(g, p, g, p) >= SATURATED).any(axis=(1, 3))
        ring = np.zeros((g, g), bool)
        ring[[0, -1], :] = ring[:, [0, -1]] = True
        data = np.zeros((g, g), bool)
        data[2:-2, 2:-2] = True
        border = ~ring & ~data
        thr = _otsu(vals[~ring])
        lo, hi = vals[~ring & (vals < thr)], vals[~ring & (vals >= thr)]
        if len(lo) == 0 or len(hi) == 0 or hi.mean() - lo.mean() < 30.0:
            return None
        bright = vals >= thr
        unknown = np.abs(vals - thr) < 0.35 * (hi.mean() - lo.mean())
        if np.median(vals[bright & ~unknown & ~ring]) < SATURATED - 15:
            unknown |= saturated
        unknown |= bright & (cv2.dilate(unknown.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
        if not unknown[~ring].any():
            return None
        known = ~unknown
        if (known & border).sum() < 12 or bright[known & border].any():
            return None
        if self.use_ring and ((known & ring).sum() < 12 or not bright[known & ring].all()):
            return None
        k_data = known[2:-2, 2:-2].ravel()
        if k_data.sum() < self.min_known_bits:
            return None
        wrong = ((self.codes != bright[2:-2, 2:-2].ravel()) & k_data).sum(axis=2)      # (ids, rotations)
        exact = np.argwhere(wrong == 0)
        if len(exact) != 1 or (wrong <= 1).sum() != 1:
            return None
        marker_id, rot = int(exact[0][0]), int(exact[0][1])
        if marker_id not in allowed_ids:
            return None
        # the sampled grid is the marker turned `rot` quarter turns counter-clockwise: its TL is quad corner -rot
        return marker_id, np.roll(np.asarray(quad_px, np.float64), rot, axis=0)
