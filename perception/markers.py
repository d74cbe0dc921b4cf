"""ArUco marker detection: OpenCV's ArucoDetector plus an unbiased edge-line corner refinement (pixels).

OpenCV's SUBPIX/CONTOUR corners sit 0.2-0.7 px inside the true square and CORNER_REFINE_APRILTAG returns corners
shifted by about +0.5 px in x and y on this version (measured against the synthetic renderer,
tests/perception/test_markers.py). The edge refinement here finds each of the four outer border edges as the
50 % crossing between the black border and the white quiet zone along many profiles, fits a line per edge and
intersects adjacent lines: a blurred step crosses its mid level exactly at the true edge, so it is unbiased.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perception.errors import PerceptionError
from perception.glare import SATURATED, GlareDecoder
from perception.marker_fit import MarkerTextures, fit_marker


def marker_corners_M(size_m: float) -> np.ndarray:
    """The four corners (4, 3) of a square marker of side `size_m` (m) in its own frame M: x right, y up, z out of
    the marker, in OpenCV's order TL, TR, BR, BL."""
    h = size_m / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])

DICTIONARIES = {name: getattr(cv2.aruco, name) for name in dir(cv2.aruco) if name.startswith("DICT_")}
REFINEMENTS = {"none": cv2.aruco.CORNER_REFINE_NONE, "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
               "contour": cv2.aruco.CORNER_REFINE_CONTOUR, "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
               "edge": cv2.aruco.CORNER_REFINE_NONE, "model": cv2.aruco.CORNER_REFINE_NONE}
_APRILTAG_SHIFT_PX = 0.5
# Smallest marker side (px, facing the camera at the working distance) found in >= 95 % of frames under 6 px motion
# blur on the generated images; 26-32 px markers were found in 69 % there (92-100 % under the other conditions
# except glare), 16-20 px ones in 3 % (benchmarks/bench_perception.py, docs/perception.md).
MIN_MARKER_SIDE_PX = 32.0


def marker_side_px(size_m: float, f_px: float, distance_m: float) -> float:
    """Side (px) of a marker of black-square side size_m facing the camera from distance_m, focal length f_px."""
    return f_px * size_m / distance_m


@dataclass(frozen=True)
class Detection:
    """One detected marker: its id and its four corners (4, 2) in pixels, OpenCV order TL, TR, BR, BL."""

    marker_id: int
    corners_px: np.ndarray

    @property
    def side_px(self) -> float:
        """Mean side length of the detected square in pixels."""
        return float(np.mean(np.linalg.norm(self.corners_px - np.roll(self.corners_px, -1, axis=0), axis=1)))


@dataclass(frozen=True)
class DetectorConfig:
    """Marker dictionary name (e.g. DICT_4X4_50) and corner refinement (none|subpix|contour|apriltag|edge|model).

    `model` starts from the edge corners and fits the marker's blurred, tone-mapped bit pattern to the image
    (perception/marker_fit.py); it keeps the edge corners where that fit fails. `quiet_zone_frac`: the white margin
    around each marker as a fraction of its side (the model needs it).

    `second_pass`: when a group of wanted ids (a part) has no detection, detect again on a sharpened and then on a
    contrast-normalised (CLAHE) image, keeping only ids the earlier passes missed.
    `image_gamma`: the camera's encoding gamma (1.0 linear, about 2.2 for sRGB output); the edge refinement finds
    the 50 % crossing in linear light, so a gamma-encoded image is linearised for it (otherwise corners move
    towards the dark side, about 0.5 px inward on a blurred 20 px marker at gamma 2.2).
    """

    dictionary: str = "DICT_4X4_50"
    corner_refinement: str = "model"
    second_pass: bool = True
    image_gamma: float = 1.0
    quiet_zone_frac: float = 1.0 / 6.0


def _parameters(refinement: int) -> cv2.aruco.DetectorParameters:
    """OpenCV detector parameters tuned for small, blurred markers (measured on tests/perception/imagegen.py).

    Bits are sampled on an 8 px grid per cell with a quarter-cell margin (OpenCV: 4 px, 0.13), which reads the bits
    of 15-25 px markers under blur more often; a looser polygon fit keeps the rounded corners of blurred squares.
    """
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = refinement
    params.perspectiveRemovePixelPerCell = 8
    params.perspectiveRemoveIgnoredMarginPerCell = 0.25
    params.polygonalApproxAccuracyRate = 0.05
    return params


def sharpened(gray: np.ndarray) -> np.ndarray:
    """Unsharp mask (sigma 2 px, amount 1): steepens blurred marker edges before thresholding."""
    return cv2.addWeighted(gray, 2.0, cv2.GaussianBlur(gray, (0, 0), 2.0), -1.0, 0)


def contrast_normalised(gray: np.ndarray) -> np.ndarray:
    """CLAHE (clip 2, 8x8 tiles): lifts markers in dark, glared or gamma-compressed regions."""
    return cv2.createCLAHE(2.0, (8, 8)).apply(gray)


class MarkerDetector:
    """Detects markers of one dictionary in gray or BGR images; `detect` returns a list of Detection."""

    def __init__(self, config: DetectorConfig = DetectorConfig()) -> None:
        if config.dictionary not in DICTIONARIES:
            raise PerceptionError(f"unknown marker dictionary {config.dictionary!r}; valid: "
                                  f"{', '.join(sorted(DICTIONARIES))}")
        if not (np.isfinite(config.image_gamma) and 0.2 <= config.image_gamma <= 5.0):
            raise PerceptionError(f"image_gamma {config.image_gamma!r} is not a camera gamma; give 1.0 (linear) "
                                  f"to 5.0, e.g. 2.2 for sRGB")
        if config.corner_refinement not in REFINEMENTS:
            raise PerceptionError(f"unknown corner refinement {config.corner_refinement!r}; valid: "
                                  f"{', '.join(REFINEMENTS)}")
        if not (np.isfinite(config.quiet_zone_frac) and config.quiet_zone_frac > 0):
            raise PerceptionError(f"quiet_zone_frac {config.quiet_zone_frac!r} must be > 0 (the white margin around a "
                                  f"marker as a fraction of its side, e.g. 0.1667 for one bit of a 4x4 marker)")
        self.config = config
        self.dictionary = cv2.aruco.getPredefinedDictionary(DICTIONARIES[config.dictionary])
        self._glare = GlareDecoder(self.dictionary, config.quiet_zone_frac * (self.dictionary.markerSize + 2))
        self._textures = MarkerTextures(self.dictionary, config.quiet_zone_frac * (self.dictionary.markerSize + 2))
        self._detector = cv2.aruco.ArucoDetector(self.dictionary, _parameters(REFINEMENTS[config.corner_refinement]))
        levels = np.arange(256, dtype=np.float32)  # gray level -> the edge refinement's float (linear) level
        gamma = np.float32(config.image_gamma)
        self._levels = levels if config.image_gamma == 1.0 else 255.0 * (levels / 255.0) ** gamma

    def _raw(self, gray: np.ndarray) -> list[Detection]:
        corners, ids, _ = self._detector.detectMarkers(gray)
        if ids is None or len(corners) == 0:  # APRILTAG can return ids with an empty corner tuple
            return []
        return [Detection(int(i), np.asarray(c, np.float64).reshape(4, 2)) for c, i in zip(corners, ids.ravel())]

    def detect(self, image: np.ndarray, wanted: list[set[int]] | None = None) -> list[Detection]:
        """All markers in `image` (uint8 HxW or HxWx3 BGR), corners refined as configured.

        `wanted`: groups of ids (one per part); a group with no detection triggers the second pass (config).
        """
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise PerceptionError(f"image must be uint8 HxW or HxWx3, got {image.dtype} with shape {image.shape}")
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        out = self._raw(gray)
        if self.config.second_pass and wanted:
            for prepare in (sharpened, contrast_normalised):
                seen = {d.marker_id for d in out}
                if all(group & seen for group in wanted if group):
                    break
                out += [d for d in self._raw(prepare(gray)) if d.marker_id not in seen]
            seen = {d.marker_id for d in out}
            missing = set().union(*(group for group in wanted if group and not group & seen))
            if missing:
                out += self._glare_pass(gray, missing)
        if not out:
            return []
        if self.config.corner_refinement == "apriltag":
            out = [Detection(d.marker_id, d.corners_px - _APRILTAG_SHIFT_PX) for d in out]
        elif self.config.corner_refinement == "edge":
            refined = self._refine_edges(gray, [d.corners_px for d in out])
            out = [Detection(d.marker_id, c) for d, c in zip(out, refined)]
        elif self.config.corner_refinement == "model":
            out = [self._refine_model(gray, d) for d in out]
        return out

    def _glare_pass(self, gray: np.ndarray, allowed: set[int]) -> list[Detection]:
        """Markers of the `allowed` ids under glare: the detector's rejected squares decoded with the glare-hit
        cells unknown (perception/glare.py); only on images with saturated pixels."""
        if not (gray >= SATURATED).any():
            return []
        out: list[Detection] = []
        for c in self._detector.detectMarkers(gray)[2]:
            found = self._glare.decode(gray, np.asarray(c, np.float64).reshape(4, 2),
                                       allowed - {d.marker_id for d in out})
            if found is not None:
                out.append(Detection(*found))
        return out

    def _refine_model(self, gray: np.ndarray, d: Detection) -> Detection:
        """The marker model fitted from the edge corners on a crop (marker, quiet zone, blur reach)."""
        start = self._refine_edges(gray, d.corners_px)
        m = int(np.ceil((self._textures.quiet_cells + 0.4) * d.side_px / self._textures.n_cells)) + 3
        x0, y0 = np.maximum(np.floor(start.min(axis=0)).astype(int) - m, 0)
        x1, y1 = np.ceil(start.max(axis=0)).astype(int) + m + 1
        offset = np.array([x0, y0], np.float64)
        fit = fit_marker(gray[y0:y1, x0:x1], start - offset, d.marker_id, self._textures, self.config.image_gamma)
        return Detection(d.marker_id, fit.corners_px + offset if fit.ok else start)

    def _refine_edges(self, gray: np.ndarray, corners_px: np.ndarray | list[np.ndarray]) -> np.ndarray:
        """Edge-refined corners of one marker (4, 2) or of M markers ((M, 4, 2) or a list of (4, 2)), computed in
        one pass on float crops around the markers (linearised when image_gamma != 1) laid side by side."""
        C = np.asarray(corners_px, np.float64)
        if C.ndim == 2:
            return self._refine_edges(gray, C[None])[0]
        m, pad = 10, 8  # m: beyond the profiles' reach (<= 4 px) plus the raw corners' error
        crops, origins = [], []
        for c in C:
            x0, y0 = np.maximum(np.floor(c.min(axis=0)).astype(int) - m, 0)
            x1, y1 = np.ceil(c.max(axis=0)).astype(int) + m + 1
            # a replicated border where the image clips the crop: samples there read what they read on the image
            crops.append(cv2.copyMakeBorder(gray[y0:y1, x0:x1], pad, pad, pad, pad, cv2.BORDER_REPLICATE))
            origins.append((x0, y0))
        atlas = np.zeros((max(c.shape[0] for c in crops), sum(c.shape[1] for c in crops)), np.uint8)
        shift = np.empty((len(crops), 2))
        x = 0
        for k, (crop, (x0, y0)) in enumerate(zip(crops, origins)):
            atlas[:crop.shape[0], x:x + crop.shape[1]] = crop
            shift[k] = (x + pad - x0, pad - y0)
            x += crop.shape[1]
        return refine_corners_edges(self._levels[atlas], C + shift[:, None]) - shift[:, None]


def _edge_points(gray: np.ndarray, a: np.ndarray, b: np.ndarray, inward: np.ndarray,
                 bit_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel points (N, 2) on the border edges a[k]->b[k] (arrays (E, 2), bit size (E,) px) and the edge k of
    each (N,), sorted by edge: the mid-level crossings of profiles along the normal, all edges in one remap."""
    n_samples = np.clip(np.linalg.norm(b - a, axis=1), 6, 80).astype(int)
    edge_of = np.repeat(np.arange(len(a)), n_samples)
    j = np.arange(len(edge_of)) - np.repeat(np.cumsum(n_samples) - n_samples, n_samples)
    t = 0.12 + 0.76 * j / (n_samples[edge_of] - 1)  # stay away from the corners, where two edges blur together
    # profile reach: within the border bit inside and the quiet zone outside; samples every 0.25 px from -r to r
    r = np.clip(0.75 * np.asarray(bit_px, np.float64), 1.0, 4.0)[edge_of]
    n_s = np.ceil((r + 1e-9 + r) / 0.25).astype(int)
    s = -r[:, None] + 0.25 * np.arange(n_s.max())[None, :]
    inside = np.arange(s.shape[1])[None, :] < n_s[:, None]
    base = a[edge_of] + t[:, None] * (b - a)[edge_of]
    normal = inward[edge_of]
    # sample (x, y) = base - s * normal; s > 0: outside the marker
    map_x = (base[:, :1] - s * normal[:, :1]).astype(np.float32)
    map_y = (base[:, 1:] - s * normal[:, 1:]).astype(np.float32)
    prof = cv2.remap(gray, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    rows = np.arange(len(prof))
    k = np.maximum(1, n_s // 5)  # samples averaged for the dark (inner) and bright (outer) levels
    first_k = np.arange(k.max())[None, :] < k[:, None]
    dark = np.where(first_k, prof[:, :k.max()], 0.0).sum(axis=1, dtype=np.float32) / k
    last = np.minimum((n_s - k)[:, None] + np.arange(k.max())[None, :], n_s[:, None] - 1)
    bright = np.where(first_k, prof[rows[:, None], last], 0.0).sum(axis=1, dtype=np.float32) / k
    good = bright - dark > 20.0  # a real border/quiet-zone step; otherwise the profile says nothing
    mid = 0.5 * (dark + bright)
    above = (prof >= mid[:, None]) & inside
    first = np.argmax(above, axis=1)  # first sample at or above the mid level, walking outward
    good &= (first > 0) & above[rows, first]
    i = np.clip(first, 1, n_s - 1)
    p0, p1 = prof[rows, i - 1], prof[rows, i]
    frac = np.where(p1 > p0, (mid - p0) / np.maximum(p1 - p0, 1e-6), 0.5)
    s_edge = s[rows, i - 1] + frac * (s[:, 1] - s[:, 0])
    edge = base - s_edge[:, None] * normal
    return edge[good], edge_of[good]


def _group_median(values: np.ndarray, group: np.ndarray, n_groups: int) -> np.ndarray:
    """Median of `values` per group label 0..n_groups-1 (0 for an empty group)."""
    if len(values) == 0:
        return np.zeros(n_groups)
    v = values[np.lexsort((values, group))]
    n = np.bincount(group, minlength=n_groups)
    start = np.cumsum(n) - n
    lo = np.minimum(start + np.maximum(n - 1, 0) // 2, len(v) - 1)
    hi = np.minimum(start + n // 2, len(v) - 1)
    return np.where(n > 0, 0.5 * (v[lo] + v[hi]), 0.0)


def _fit_lines(points: np.ndarray, edge: np.ndarray, n_edges: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Total-least-squares lines through the points (N, 2) of each edge label (N,): points (E, 2) and unit
    directions (E, 2), refitted once without outliers; `ok` (E,) is False for an edge with fewer than 4 points."""
    keep = np.ones(len(points), bool)
    ok = np.bincount(edge, minlength=n_edges) >= 4
    for it in range(2):
        e, p = edge[keep], points[keep]
        n = np.maximum(np.bincount(e, minlength=n_edges), 1)
        c = np.column_stack([np.bincount(e, p[:, 0], n_edges), np.bincount(e, p[:, 1], n_edges)]) / n[:, None]
        q = p - c[e]
        sxx, syy = np.bincount(e, q[:, 0] ** 2, n_edges), np.bincount(e, q[:, 1] ** 2, n_edges)
        theta = 0.5 * np.arctan2(2.0 * np.bincount(e, q[:, 0] * q[:, 1], n_edges), sxx - syy)  # principal axis
        d = np.column_stack([np.cos(theta), np.sin(theta)])
        if it == 0:
            res = np.abs(q[:, 1] * d[e, 0] - q[:, 0] * d[e, 1])
            lim = np.maximum(3.0 * _group_median(res, e, n_edges) * 1.4826, 0.05)
            keep[np.flatnonzero(keep)[res > lim[e]]] = False
    return c, d, ok & (np.bincount(edge[keep], minlength=n_edges) >= 4)


def refine_corners_edges(gray: np.ndarray, corners_px: np.ndarray) -> np.ndarray:
    """Corners (4, 2), or (M, 4, 2) of M markers at once, refined as intersections of lines fitted to the four
    outer border edges (pixels)."""
    corners_px = np.asarray(corners_px, np.float64)
    C = corners_px.reshape(-1, 4, 2)
    a, b = C, C[:, [1, 2, 3, 0]]  # edge k runs from corner k to corner k + 1
    lengths = np.linalg.norm(b - a, axis=2)
    side = lengths.mean(axis=1)
    bit_px = side / 6.0  # 4x4 data bits plus the one-bit border: 6 bits across; larger grids only shrink r
    d = (b - a) / np.maximum(lengths, 1e-9)[..., None]
    inward = np.stack([-d[..., 1], d[..., 0]], axis=-1)
    inward[np.sum(inward * (C.mean(axis=1)[:, None] - 0.5 * (a + b)), axis=2) < 0] *= -1.0
    n = len(C)
    c, dd, ok = _fit_lines(*_edge_points(gray, a.reshape(-1, 2), b.reshape(-1, 2), inward.reshape(-1, 2),
                                         np.repeat(bit_px, 4)), 4 * n)
    c, dd = c.reshape(n, 4, 2), dd.reshape(n, 4, 2)
    # corner k joins edge k-1 (into it) and edge k: c1 + u d1 = c2 + v d2
    c1, d1 = c[:, [3, 0, 1, 2]], dd[:, [3, 0, 1, 2]]
    cross = d1[..., 0] * dd[..., 1] - d1[..., 1] * dd[..., 0]
    parallel = np.abs(cross) < 1e-6
    g = c - c1
    u = (g[..., 0] * dd[..., 1] - g[..., 1] * dd[..., 0]) / np.where(parallel, 1.0, cross)
    refined = c1 + u[..., None] * d1
    # keep the detector's corners where an edge had too few samples (tiny or clipped marker), two edges are
    # parallel, or the refinement ran off (occluded edge): the raw corners are safer there
    good = ok.reshape(n, 4).all(axis=1) & ~parallel.any(axis=1)
    good &= np.linalg.norm(refined - C, axis=2).max(axis=1) <= np.maximum(2.0, 0.2 * side)
    out = np.where(good[:, None, None], refined, C)
    return out.reshape(corners_px.shape)
