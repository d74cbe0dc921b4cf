"""Marker corners by fitting a blurred, tone-mapped model of the marker's known bit pattern to the image (pixels).

Edge lines need a flat level on each side of the border; blur wider than a bit leaves none, and a gamma-encoded
image moves 50 % crossings to the dark side. The model here covers the marker, its quiet zone and a thin ring
outside. In linear light it is L = c + (a - c) k*B + (b - c) k*W: B and W are the black and white cells of the
marker (its id's bits) and the white quiet zone, warped into the image by the homography of the four corners; c is
the level outside the quiet zone; k is an anisotropic Gaussian point-spread function with covariance S (motion blur
and defocus to their second moment). The image is E = 255 (L / 255) ** (1 / gamma). Gauss-Newton with Levenberg-
Marquardt damping fits the corners (8), S (3), a, b, c and gamma to robustly weighted residuals, with analytic
derivatives; saturated pixels (glare) are left out. Pixel centres are at integer coordinates, as in OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perception.glare import SATURATED

_T = 6             # texels per marker cell
_RING = 0.35       # cells beyond the quiet zone inside the fitted region (they fix the outside level c)
_MAX_ITER = 8
_MAX_PIXELS = 2500   # pixels fitted per marker
_STEP_DONE_PX = 0.02   # a corner step below this ends the fit
_STEP_OK_PX = 0.05     # a fit out of iterations is kept when its last corner step was below this


@dataclass(frozen=True)
class MarkerFit:
    """A fitted marker: corners (4, 2) px, PSF covariance (2, 2) px^2, gamma, rms residual over the contrast b - a,
    and whether the fit converged to an accepted result (otherwise corners_px are the start corners)."""

    corners_px: np.ndarray
    psf_cov_px2: np.ndarray
    gamma: float
    rel_rms: float
    ok: bool


class MarkerTextures:
    """Black/white indicator textures (2 channels) of each marker id of one dictionary with its quiet zone."""

    def __init__(self, dictionary: cv2.aruco.Dictionary, quiet_cells: float) -> None:
        self.dictionary = dictionary
        self.n_cells = int(dictionary.markerSize) + 2
        self.quiet_cells = float(quiet_cells)
        self._cache: dict[int, np.ndarray] = {}

    @property
    def pad_texels(self) -> int:
        """Texels of quiet zone plus one empty texel on each side of the marker square."""
        return int(round(self.quiet_cells * _T)) + 1

    def texture(self, marker_id: int) -> np.ndarray:
        """(N, N, 2) float32: channel 0 black cells, channel 1 white cells and quiet zone."""
        if marker_id not in self._cache:
            bits = cv2.aruco.generateImageMarker(self.dictionary, marker_id, self.n_cells, borderBits=1) > 127
            white = np.kron(bits, np.ones((_T, _T))).astype(np.float32)
            q = self.pad_texels - 1
            white = np.pad(white, q, constant_values=1.0)
            black = np.pad(np.kron(~bits, np.ones((_T, _T))).astype(np.float32), q)
            self._cache[marker_id] = np.pad(np.dstack([black, white]), ((1, 1), (1, 1), (0, 0)))
        return self._cache[marker_id]

    def texel_to_cell(self) -> np.ndarray:
        """3x3 map from texel coordinates (centres at integers) to cell coordinates (marker square [0, n]^2)."""
        p = self.pad_texels
        return np.array([[1.0 / _T, 0.0, (0.5 - p) / _T],
                         [0.0, 1.0 / _T, (0.5 - p) / _T],
                         [0.0, 0.0, 1.0]])


def _homography(cells_n: int, corners: np.ndarray) -> np.ndarray:
    """3x3 map from cell coordinates (square [0, n]^2, TL TR BR BL) to pixels at `corners`."""
    src = np.float32([[0, 0], [cells_n, 0], [cells_n, cells_n], [0, cells_n]])
    return cv2.getPerspectiveTransform(src, np.float32(corners)).astype(np.float64)


def _apply(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points (N, 2) mapped by the homography H (written out: a BLAS product of this shape is slow under load)."""
    x, y = pts[:, 0], pts[:, 1]
    z = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    return np.column_stack([(H[0, 0] * x + H[0, 1] * y + H[0, 2]) / z, (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / z])


def _kernel(S: np.ndarray) -> np.ndarray:
    """Normalised Gaussian kernel (float32) of covariance S (px^2)."""
    a, b, c = S[0, 0], S[0, 1], S[1, 1]
    top = 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b * b)       # largest eigenvalue
    r = int(min(max(np.ceil(3.0 * np.sqrt(top)), 1), 12))
    x = np.arange(-r, r + 1, dtype=np.float64)
    det = a * c - b * b
    g = np.exp(-0.5 * (c * x[None, :] ** 2 - 2.0 * b * x[None, :] * x[:, None] + a * x[:, None] ** 2) / det)
    return np.float32(g / g.sum())


def _normal_equations(J: np.ndarray, w: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """J^T W J and J^T W r in row blocks (small products stay single-threaded in BLAS, far faster under load)."""
    N, g = np.zeros((J.shape[1], J.shape[1])), np.zeros(J.shape[1])
    for i in range(0, len(J), 256):
        JW = J[i:i + 256] * w[i:i + 256, None]
        N += JW.T @ J[i:i + 256]
        g += JW.T @ r[i:i + 256]
    return N, g


def fit_marker(gray: np.ndarray, corners_px: np.ndarray, marker_id: int, textures: MarkerTextures,
               gamma: float = 1.0, fit_gamma: bool = True) -> MarkerFit:
    """Fit the marker model to `gray` (uint8 or float HxW, a crop holding the marker with its quiet zone and a few
    pixels more) starting from `corners_px` (4, 2) and the tone curve's `gamma`; see the module docstring. Returns
    the start corners with ok=False when the fit does not converge, leaves the start by more than a fifth of the side
    or fits badly."""
    img = np.asarray(gray, np.float32)
    return _fit(img, img >= SATURATED, np.asarray(corners_px, np.float64).reshape(4, 2), marker_id, textures,
                float(gamma), fit_gamma)


def _fit(img: np.ndarray, saturated: np.ndarray, c0: np.ndarray, marker_id: int, textures: MarkerTextures,
         gamma: float, fit_gamma: bool) -> MarkerFit:
    h, w = img.shape
    n = textures.n_cells
    side = float(np.mean(np.linalg.norm(c0 - np.roll(c0, -1, axis=0), axis=1)))
    fail = MarkerFit(c0, np.full((2, 2), np.nan), gamma, np.inf, False)
    if side < 6.0:
        return fail
    tex = textures.texture(marker_id)
    A = textures.texel_to_cell()
    # fitted region: pixels whose cell coordinates lie within the quiet zone plus a thin ring, away from the crop edge
    yy, xx = np.mgrid[0:h, 0:w]
    pix = np.column_stack([xx.ravel(), yy.ravel()]).astype(np.float64)
    u = _apply(np.linalg.inv(_homography(n, c0)), pix)
    lim = textures.quiet_cells + _RING
    inside = np.all((u > -lim) & (u < n + lim), axis=1)
    inside &= (pix[:, 0] >= 2) & (pix[:, 0] < w - 2) & (pix[:, 1] >= 2) & (pix[:, 1] < h - 2)
    idx = np.flatnonzero(inside)
    if len(idx) > _MAX_PIXELS:      # large markers: a regular subset (the blurred edges are smooth at 2 px spacing)
        idx = idx[::int(np.ceil(len(idx) / _MAX_PIXELS))]
    data = img.ravel()[idx].astype(np.float64)
    usable = ~saturated.ravel()[idx]
    if usable.sum() < 8 * n * n:
        return fail
    pts = pix[idx]
    inner = np.all((u[idx] > 0) & (u[idx] < n), axis=1) & usable
    lo, hi = np.percentile(data[inner], [10, 90]) if inner.sum() > 10 else (0.0, 255.0)
    if hi - lo < 15.0:
        return fail
    lin = lambda e: 255.0 * (np.clip(e, 1.0, 255.0) / 255.0) ** gamma  # noqa: E731
    ring = usable & ~np.all((u[idx] > -textures.quiet_cells) & (u[idx] < n + textures.quiet_cells), axis=1)
    c_out = float(np.median(data[ring])) if ring.sum() > 10 else hi
    params = dict(c=c0.copy(), S=np.eye(2), a=lin(lo), b=lin(hi), o=lin(c_out), g=float(gamma))

    def model(p):
        sharp = cv2.warpPerspective(tex, _homography(n, p["c"]) @ A, (w, h), flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        f = cv2.filter2D(sharp, cv2.CV_32F, _kernel(p["S"]), borderType=cv2.BORDER_REPLICATE)
        da, db = p["a"] - p["o"], p["b"] - p["o"]
        L = p["o"] + da * f[..., 0].astype(np.float64) + db * f[..., 1]
        KB, KW = f[..., 0].ravel()[idx].astype(np.float64), f[..., 1].ravel()[idx].astype(np.float64)
        Lc = np.clip(L.ravel()[idx], 0.5, None)
        E = 255.0 * (Lc / 255.0) ** (1.0 / p["g"])
        return E, L, Lc, KB, KW

    def jacobian(p, E, L, Lc, KB, KW):
        dE = E / (p["g"] * Lc) * (Lc > 0.5)
        # central differences at the fitted pixels (at least 2 px inside the crop)
        Lf = L.ravel()
        c0_, xp, xm, yp, ym = Lf[idx], Lf[idx + 1], Lf[idx - 1], Lf[idx + w], Lf[idx - w]
        Lx, Ly = 0.5 * (xp - xm), 0.5 * (yp - ym)
        Lxx, Lyy = xp - 2.0 * c0_ + xm, yp - 2.0 * c0_ + ym
        Lxy = 0.25 * (Lf[idx + w + 1] - Lf[idx + w - 1] - Lf[idx - w + 1] + Lf[idx - w - 1])
        # a corner moves the model by -grad L . dx/dc; dx/dc through dH/dc (finite differences of the 3x3 map)
        H = _homography(n, p["c"])
        Hn = H / H[2, 2]
        dH = np.empty((9, 8))
        for j in range(8):
            cj = p["c"].copy()
            cj.flat[j] += 1e-4
            Hj = _homography(n, cj)
            dH[:, j] = (Hj / Hj[2, 2] - Hn).ravel() / 1e-4
        ut = np.column_stack([_apply(np.linalg.inv(Hn), pts), np.ones(len(pts))])
        z = ut[:, 0] * Hn[2, 0] + ut[:, 1] * Hn[2, 1] + Hn[2, 2]
        gx, gy = Lx / z, Ly / z
        gz = -(gx * pts[:, 0] + gy * pts[:, 1])
        G = np.concatenate([gx[:, None] * ut, gy[:, None] * ut, gz[:, None] * ut], axis=1)
        J = np.empty((len(pts), 15 if fit_gamma else 14))
        J[:, :8] = -np.einsum("nk,kj->nj", G, dH)     # einsum: no threaded BLAS for this thin product
        # d(k*f)/dS = 1/2 grad grad^T (k*f) for a Gaussian k (the heat equation)
        J[:, 8], J[:, 9], J[:, 10], J[:, 11], J[:, 12], J[:, 13] = 0.5 * Lxx, Lxy, 0.5 * Lyy, KB, KW, 1.0 - KB - KW
        J[:, :14] *= dE[:, None]
        if fit_gamma:
            J[:, 14] = -E * np.log(Lc / 255.0) / p["g"] ** 2
        return J

    def step(p, delta):
        q = dict(p)
        q["c"] = p["c"] + delta[:8].reshape(4, 2)
        S = p["S"] + np.array([[delta[8], delta[9]], [delta[9], delta[10]]])
        ev, V = np.linalg.eigh(S)
        q["S"] = V @ np.diag(np.clip(ev, 0.09, 25.0)) @ V.T
        q["a"], q["b"], q["o"] = p["a"] + delta[11], p["b"] + delta[12], p["o"] + delta[13]
        if fit_gamma:
            q["g"] = float(np.clip(p["g"] + delta[14], 0.4, 4.0))
        return q

    def weights(r):
        s = max(1.4826 * float(np.median(np.abs(r[usable]))), 1.0)
        a = np.abs(r) / (2.0 * s)
        return np.where(usable, np.where(a <= 1.0, 1.0, 1.0 / np.maximum(a, 1e-9)), 0.0)

    E, *rest = model(params)
    r = data - E
    wts = weights(r)
    cost = float(np.sum(wts * r * r))
    lam = 1e-3
    converged = False
    delta = np.zeros(15)
    for _ in range(_MAX_ITER):
        J = jacobian(params, E, *rest)
        N, gvec = _normal_equations(J, wts, r)
        D = np.diag(np.maximum(np.diag(N), 1e-9))
        improved = False
        for _ in range(6):
            try:
                delta = np.linalg.solve(N + lam * D, gvec)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            trial = step(params, delta)
            E_t, *rest_t = model(trial)
            r_t = data - E_t
            cost_t = float(np.sum(wts * r_t * r_t))
            if cost_t < cost:
                params, E, rest, r, cost = trial, E_t, rest_t, r_t, cost_t
                lam = max(lam / 3.0, 1e-6)
                improved = True
                break
            lam *= 4.0
        if not improved:
            converged = True
            break
        wts = weights(r)
        cost = float(np.sum(wts * r * r))
        if np.max(np.abs(delta[:8])) < _STEP_DONE_PX:
            converged = True
            break
    corners = params["c"]
    contrast = 255.0 * (max(params["b"], 1.0) / 255.0) ** (1 / params["g"]) - \
        255.0 * (max(params["a"], 1.0) / 255.0) ** (1 / params["g"])
    rel = float(np.sqrt(np.sum(wts * r * r) / max(np.sum(wts), 1.0))) / max(contrast, 1e-6)
    moved = float(np.max(np.linalg.norm(corners - c0, axis=1)))
    converged = converged or np.max(np.abs(delta[:8])) < _STEP_OK_PX
    ok = converged and contrast > 15.0 and moved <= max(3.0, 0.2 * side) and rel < 0.25
    return MarkerFit(corners if ok else c0, params["S"], params["g"], rel, ok)
