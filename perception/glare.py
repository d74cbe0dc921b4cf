"""A marker decoder for glare: every id and rotation tested against the cells with a fitted highlight (pixels).

A specular highlight lights up a few cells of a marker: black cells under it read grey or white, so OpenCV's
decoder rejects the marker (or, rarely, reads another id). Glare only adds light, smoothly. Here a candidate square is
rectified to its cells (quiet-zone ring, border, data bits) and every hypothesis (id, rotation) of the dictionary is
fitted as cell value = dark + (white - dark) * bit + A * exp(-|x - x0|^2 / (2 s^2)), A >= 0, over a few highlight
centres x0 near the brightest anomaly and widths s; saturated cells are left out. The square is accepted as id k only
when: the best hypothesis is id k, one of the ids asked for; it fits within `max_rms` of the contrast; and every other
id and rotation fits worse by at least `margin` cells' worth of full contrast. Candidates are the squares OpenCV's
detector found and rejected that show a highlight (a cell brighter than the white or one between the levels).
"""

from __future__ import annotations

import cv2
import numpy as np

SATURATED = 250     # grey level (uint8) at and above which a pixel is glare
_CELL_PX = 8        # cell size of the rectified marker
_MARGIN = 0.3       # cell fraction left out on each side when averaging a cell


class GlareDecoder:
    """Decodes candidate squares of one dictionary whose cells a highlight may have lit."""

    def __init__(self, dictionary: cv2.aruco.Dictionary, quiet_cells: float, max_rms: float = 0.12,
                 margin: float = 0.3) -> None:
        self.n = int(dictionary.markerSize)
        g = self.n + 4                                   # quiet-zone ring, border, data, border, ring
        n_ids = int(dictionary.bytesList.shape[0])
        pats = []
        for i in range(n_ids):
            m = cv2.aruco.generateImageMarker(dictionary, i, self.n + 2, borderBits=1) > 127
            for k in range(4):      # the cells as sampled when the square is seen turned k quarter turns
                pats.append(np.pad(np.rot90(m, k), 1, constant_values=True).ravel())
        self.patterns = np.array(pats, np.float64)       # (ids * 4, g * g), white = 1
        self.use = np.ones((g, g), bool)
        if quiet_cells < 0.9:                            # no full cell of quiet zone: leave the ring out
            self.use[[0, -1], :] = self.use[:, [0, -1]] = False
        yy, xx = np.mgrid[0:g, 0:g] + 0.5
        self.cell_xy = np.column_stack([xx.ravel(), yy.ravel()])
        self.max_rms, self.margin = float(max_rms), float(margin)

    def _cells(self, gray: np.ndarray, quad_px: np.ndarray) -> np.ndarray:
        """Mean grey level of each cell's centre (g, g) of the square quad_px rectified."""
        n, p = self.n, _CELL_PX
        g = n + 4
        dst = np.float32([[p, p], [(g - 1) * p, p], [(g - 1) * p, (g - 1) * p], [p, (g - 1) * p]])
        H = cv2.getPerspectiveTransform(np.float32(quad_px), dst)
        img = cv2.warpPerspective(gray, H, (g * p, g * p), flags=cv2.INTER_LINEAR).astype(np.float32)
        m = int(round(_MARGIN * p))
        return img.reshape(g, p, g, p)[:, m:p - m, :, m:p - m].mean(axis=(1, 3)).astype(np.float64)

    def decode(self, gray: np.ndarray, quad_px: np.ndarray, allowed_ids: set[int]) -> tuple[int, np.ndarray] | None:
        """(id, corners TL TR BR BL) of the candidate square quad_px (4, 2), or None unless it passes every check."""
        vals = self._cells(gray, quad_px)
        g = vals.shape[0]
        border = np.zeros((g, g), bool)
        border[1:-1, 1:-1] = True
        border[2:-2, 2:-2] = False
        ring = np.zeros((g, g), bool)
        ring[[0, -1], :] = ring[:, [0, -1]] = True
        dark = float(np.median(vals[border]))
        white = float(np.percentile(vals[self.use & ~border], 75)) if not self.use[0, 0] else \
            float(np.median(vals[ring]))
        contrast = white - dark
        if not contrast >= 30.0:
            return None
        lit = (vals > white + 0.1 * contrast) | ((vals > dark + 0.3 * contrast) & (vals < white - 0.3 * contrast))
        lit &= ~ring
        if not lit.any():
            return None     # no highlight: OpenCV's decoder has judged this square already
        w = (self.use & (vals < SATURATED)).ravel().astype(np.float64)
        v = vals.ravel()
        # highlight shapes: centres around the lit cells' centroid, three widths (cells)
        c = np.average(self.cell_xy, axis=0, weights=(np.maximum(vals - dark, 0) * lit).ravel() + 1e-9)
        offs = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
        centres = (c + np.stack(np.meshgrid(offs, offs), -1).reshape(-1, 2))
        d2 = ((self.cell_xy[None, :, :] - centres[:, None, :]) ** 2).sum(axis=2)
        G = np.concatenate([np.exp(-d2 / (2 * s * s)) for s in (0.6, 1.0, 1.6)])          # (S, cells)
        P = self.patterns
        # least squares of v on [1, P_k, G_s] for every hypothesis k and shape s, from sums (normal equations)
        wv = w * v
        n_, sP, sG = w.sum(), P @ w, G @ w
        sPG, sGG = (P * w) @ G.T, (G * G) @ w
        sv, sPv, sGv, svv = wv.sum(), P @ wv, G @ wv, wv @ v
        K, S = P.shape[0], G.shape[0]
        N = np.empty((K, S, 3, 3))
        N[..., 0, 0] = n_
        N[..., 0, 1] = N[..., 1, 0] = N[..., 1, 1] = sP[:, None]
        N[..., 0, 2] = N[..., 2, 0] = sG[None, :]
        N[..., 1, 2] = N[..., 2, 1] = sPG
        N[..., 2, 2] = sGG[None, :]
        r = np.empty((K, S, 3))
        r[..., 0], r[..., 1], r[..., 2] = sv, sPv[:, None], sGv[None, :]
        N[..., [0, 1, 2], [0, 1, 2]] += 1e-9
        theta = np.linalg.solve(N, r[..., None])[..., 0]
        sse = svv - np.einsum("ksi,ksi->ks", theta, r)
        bad = (theta[..., 2] < 0) | (theta[..., 1] < 0.5 * contrast)     # glare only adds light; white is white
        sse[bad] = np.inf
        best = sse.min(axis=1)                                            # per hypothesis
        order = np.argsort(best)
        k1, k2 = int(order[0]), int(order[1])
        marker_id, rot = divmod(k1, 4)
        if marker_id not in allowed_ids or not np.isfinite(best[k1]):
            return None
        if np.sqrt(max(best[k1], 0.0) / n_) > self.max_rms * contrast:
            return None
        if best[k2] - best[k1] < self.margin * contrast ** 2:
            return None
        # the sampled grid is the marker turned `rot` quarter turns counter-clockwise: its TL is quad corner -rot
        return marker_id, np.roll(np.asarray(quad_px, np.float64), rot, axis=0)
