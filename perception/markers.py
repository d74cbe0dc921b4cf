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
            out = [Detection(d.marker_id, self._refine_edges(gray, d.corners_px)) for d in out]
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

    def _refine_edges(self, gray: np.ndarray, corners_px: np.ndarray) -> np.ndarray:
        """Edge-refined corners, computed on a float crop around the marker (linearised when image_gamma != 1)."""
        m = 10  # beyond the profiles' reach (<= 4 px) plus the raw corners' error
        x0, y0 = np.maximum(np.floor(corners_px.min(axis=0)).astype(int) - m, 0)
        x1, y1 = np.ceil(corners_px.max(axis=0)).astype(int) + m + 1
        g = gray[y0:y1, x0:x1].astype(np.float32)
        if self.config.image_gamma != 1.0:
            g = 255.0 * (g / 255.0) ** np.float32(self.config.image_gamma)
        offset = np.array([x0, y0], np.float64)
        return refine_corners_edges(g, corners_px - offset) + offset


def _edge_points(gray: np.ndarray, a: np.ndarray, b: np.ndarray, inward: np.ndarray, bit_px: float) -> np.ndarray:
    """Sub-pixel points (N, 2) on the border edge a->b: the mid-level crossing of profiles along the normal."""
    length = float(np.linalg.norm(b - a))
    n_samples = int(np.clip(length, 6, 80))
    t = np.linspace(0.12, 0.88, n_samples)  # stay away from the corners, where two edges blur together
    r = float(np.clip(0.75 * bit_px, 1.0, 4.0))  # within the border bit inside and the quiet zone outside
    s = np.arange(-r, r + 1e-9, 0.25)
    base = a[None, :] + t[:, None] * (b - a)[None, :]
    pts = base[:, None, :] - s[None, :, None] * inward[None, None, :]  # s > 0: outside the marker
    prof = cv2.remap(gray, pts[..., 0].astype(np.float32), pts[..., 1].astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)
    k = max(1, len(s) // 5)
    dark, bright = prof[:, :k].mean(axis=1), prof[:, -k:].mean(axis=1)
    good = bright - dark > 20.0  # a real border/quiet-zone step; otherwise the profile says nothing
    mid = 0.5 * (dark + bright)
    above = prof >= mid[:, None]
    first = np.argmax(above, axis=1)  # first sample at or above the mid level, walking outward
    rows = np.arange(len(prof))
    good &= (first > 0) & above[rows, first]
    i = np.clip(first, 1, len(s) - 1)
    p0, p1 = prof[rows, i - 1], prof[rows, i]
    frac = np.where(p1 > p0, (mid - p0) / np.maximum(p1 - p0, 1e-6), 0.5)
    s_edge = s[i - 1] + frac * (s[1] - s[0])
    edge = base - s_edge[:, None] * inward[None, :]
    return edge[good]


def _fit_line(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Total-least-squares line (point, unit direction) through points, with one pass of outlier rejection."""
    for _ in range(2):
        if len(points) < 4:
            return None
        c = points.mean(axis=0)
        _, _, vt = np.linalg.svd(points - c)
        d = vt[0]
        res = np.abs((points - c) @ np.array([-d[1], d[0]]))
        keep = res <= max(3.0 * np.median(res) * 1.4826, 0.05)
        if keep.all():
            break
        points = points[keep]
    return c, d


def refine_corners_edges(gray: np.ndarray, corners_px: np.ndarray) -> np.ndarray:
    """Corners (4, 2) refined as intersections of lines fitted to the four outer border edges (pixels)."""
    corners_px = np.asarray(corners_px, np.float64)
    centre = corners_px.mean(axis=0)
    side = float(np.mean(np.linalg.norm(corners_px - np.roll(corners_px, -1, axis=0), axis=1)))
    bit_px = side / 6.0  # 4x4 data bits plus the one-bit border: 6 bits across; larger grids only shrink r
    lines = []
    for k in range(4):
        a, b = corners_px[k], corners_px[(k + 1) % 4]
        d = (b - a) / max(np.linalg.norm(b - a), 1e-9)
        inward = np.array([-d[1], d[0]])
        if inward @ (centre - 0.5 * (a + b)) < 0:
            inward = -inward
        line = _fit_line(_edge_points(gray, a, b, inward, bit_px))
        if line is None:
            return corners_px  # too few edge samples (tiny or clipped marker): keep the detector's corners
        lines.append(line)
    out = np.empty((4, 2))
    for k in range(4):
        (c1, d1), (c2, d2) = lines[(k - 1) % 4], lines[k]  # corner k joins edge k-1 (into it) and edge k
        A = np.column_stack([d1, -d2])
        if abs(np.linalg.det(A)) < 1e-6:
            return corners_px
        u = np.linalg.solve(A, c2 - c1)
        out[k] = c1 + u[0] * d1
    if np.max(np.linalg.norm(out - corners_px, axis=1)) > max(2.0, 0.2 * side):
        return corners_px  # refinement ran off (occluded edge); the raw corners are safer
    return out
