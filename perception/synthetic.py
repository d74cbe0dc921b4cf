"""Synthetic pinhole camera: renders the table, textured quads and shaded meshes with decals, plus ground truth.

Rendering is a per-pixel z-buffer over planar primitives (mesh triangles and textured quads) at `supersample`x
resolution, then area-downsampled (sensor integration), blurred and noised. Inverse depth is affine in pixel
coordinates on a plane, so each primitive's depth is three numbers. Texture pixel edges follow OpenCV's convention:
a texture of width w spans [-0.5, w - 0.5] in pixel coordinates, so its outer edges land exactly on
`corners_W`. Lens distortion is applied by remapping an ideal rendering.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import trimesh

from calibration.camera import CameraModel
from perception.errors import PerceptionError
from perception.markers import marker_corners_M
from perception.parts import PartMarkers

_NEAR_M = 0.01
# Decals and world quads lie exactly on a face or the table; they win the depth test within this relative margin
# (0.3 mm at 1 m), so coplanar geometry never hides them but anything really in front does.
_DECAL_REL_TOL = 3e-4


@dataclass
class TexturedQuad:
    """A flat texture whose image corners TL, TR, BR, BL sit at `corners_W` (metres) in its parent frame."""

    texture: np.ndarray
    corners_W: np.ndarray  # (4, 3) metres; in the world frame as a scene item, in the part frame as a decal
    name: str = ""


@dataclass
class MeshBody:
    """A rigid mesh (metres, part frame P) at pose X_WP, flat colour (BGR 0-255) and decals given in frame P."""

    name: str
    mesh: trimesh.Trimesh
    X_WP: np.ndarray
    color: tuple[float, float, float] = (170.0, 175.0, 180.0)
    decals: list[TexturedQuad] = field(default_factory=list)


@dataclass
class Table:
    """The table top: the rectangle extent_x x extent_y (metres, W) at height z_m, flat colour or a texture."""

    z_m: float = -0.15
    extent_x: tuple[float, float] = (0.15, 0.85)
    extent_y: tuple[float, float] = (-0.6, 0.6)
    color: tuple[float, float, float] = (70.0, 85.0, 95.0)
    texture: np.ndarray | None = None


@dataclass
class Lighting:
    """Directional light travelling along `direction_W`, with ambient and diffuse (Lambert) weights."""

    direction_W: tuple[float, float, float] = (0.3, -0.2, -1.0)
    ambient: float = 0.45
    diffuse: float = 0.6


@dataclass
class Scene:
    """What the synthetic camera sees: world quads and bodies on an optional table, under one light."""

    items: list[TexturedQuad | MeshBody] = field(default_factory=list)
    table: Table | None = field(default_factory=Table)
    lighting: Lighting = field(default_factory=Lighting)
    background: float = 30.0


@dataclass
class RenderedFrame:
    """One synthetic image (uint8, BGR HxWx3 or gray HxW), its stamp (ns) and the ground truth it was made from."""

    image: np.ndarray
    stamp_ns: int
    truth: dict


def marker_decal(dictionary: int | cv2.aruco.Dictionary, marker_id: int, size_m: float, X_PM: np.ndarray,
                 side_px: int = 240, quiet_frac: float = 0.25, name: str | None = None) -> TexturedQuad:
    """An ArUco marker of black-square side size_m at X_PM (frame P), with a white quiet zone of quiet_frac*size."""
    d = cv2.aruco.getPredefinedDictionary(dictionary) if isinstance(dictionary, int) else dictionary
    quiet_px = int(round(side_px * quiet_frac))
    img = cv2.aruco.generateImageMarker(d, int(marker_id), side_px, borderBits=1)
    tex = cv2.copyMakeBorder(img, quiet_px, quiet_px, quiet_px, quiet_px, cv2.BORDER_CONSTANT, value=255)
    # the texture includes the quiet zone around the black square
    corners_M = marker_corners_M(size_m * (side_px + 2 * quiet_px) / side_px)
    corners_P = corners_M @ X_PM[:3, :3].T + X_PM[:3, 3]
    return TexturedQuad(texture=tex, corners_W=corners_P, name=name or f"marker{marker_id}")


def body_with_markers(name: str, mesh: trimesh.Trimesh, X_WP: np.ndarray, layout: PartMarkers,
                      dictionary: int, quiet_frac: float = 1 / 6,
                      color: tuple[float, float, float] = (170.0, 175.0, 180.0)) -> MeshBody:
    """A MeshBody carrying the markers of `layout` as decals."""
    decals = [marker_decal(dictionary, m.id, m.size_m, m.X_PM, quiet_frac=quiet_frac) for m in layout.markers]
    return MeshBody(name, mesh, np.asarray(X_WP, float), color, decals)


def _clip_near(poly_C: np.ndarray) -> np.ndarray:
    """Clip a convex polygon (N, 3) in the camera frame to z >= near (Sutherland-Hodgman against one plane)."""
    out = []
    n = len(poly_C)
    for i in range(n):
        a, b = poly_C[i], poly_C[(i + 1) % n]
        ina, inb = a[2] >= _NEAR_M, b[2] >= _NEAR_M
        if ina:
            out.append(a)
        if ina != inb:
            s = (_NEAR_M - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out).reshape(-1, 3)


class SyntheticCamera:
    """A mock camera at X_WC (camera in world, z forward) with the model `camera`; `render` draws a Scene."""

    def __init__(self, camera: CameraModel, X_WC: np.ndarray, blur_px: float = 0.7, noise_dn: float = 3.0,
                 seed: int = 0, supersample: int = 2, color: bool = True) -> None:
        X_WC = np.asarray(X_WC, dtype=np.float64)
        if X_WC.shape != (4, 4):
            raise PerceptionError(f"X_WC must be a 4x4 pose, got shape {X_WC.shape}")
        if int(supersample) < 1:
            raise PerceptionError(f"supersample must be an integer >= 1, got {supersample}")
        self.camera = camera
        self.X_WC = X_WC
        self.blur_px = float(blur_px)
        self.noise_dn = float(noise_dn)
        self.supersample = int(supersample)
        self.color = bool(color)
        self._rng = np.random.default_rng(seed)
        self._distorted = bool(np.any(camera.dist != 0.0))
        self._undistort_map: tuple[np.ndarray, np.ndarray] | None = None
        self._margin = 0

    # -- public -----------------------------------------------------------------------------------------------
    def render(self, scene: Scene, stamp_ns: int = 0) -> RenderedFrame:
        """Render `scene` and return the image with truth {X_WC, X_WP per body, visible fraction per decal}."""
        s = self.supersample
        m = self._margin_px()
        w, h = self.camera.width + 2 * m, self.camera.height + 2 * m
        K = self.camera.K.copy()
        K[:2, 2] += m
        Kh = K.copy()
        Kh[:2, :2] *= s
        Kh[:2, 2] = K[:2, 2] * s + (s - 1) / 2.0  # pixel-centre convention of the hi-res grid
        self._Kh, self._Kh_inv = Kh, np.linalg.inv(Kh)
        self._W, self._H = w * s, h * s
        self._u = np.arange(self._W, dtype=np.float32)[None, :]
        self._v = np.arange(self._H, dtype=np.float32)[:, None]
        self._zbuf = np.zeros((self._H, self._W), np.float32)  # inverse depth; 0 = infinitely far
        self._cbuf = np.full((self._H, self._W, 3), scene.background, np.float32)
        X_CW = np.linalg.inv(self.X_WC)
        light = -np.asarray(scene.lighting.direction_W, float)
        light /= np.linalg.norm(light)
        self._light, self._lighting = light, scene.lighting

        if scene.table is not None:
            self._draw_table(scene.table, X_CW)
        bodies = [it for it in scene.items if isinstance(it, MeshBody)]
        quads = [it for it in scene.items if isinstance(it, TexturedQuad)]
        for body in bodies:
            self._draw_mesh(body, X_CW)
        visible: dict[str, float] = {}
        for q in quads:
            visible[q.name] = self._draw_quad(q.texture, q.corners_W, X_CW, -_DECAL_REL_TOL)
        for body in bodies:
            X_CP = X_CW @ np.asarray(body.X_WP, float)
            for d in body.decals:
                visible[f"{body.name}/{d.name}"] = self._draw_quad(d.texture, d.corners_W, X_CP, -_DECAL_REL_TOL)

        img = cv2.resize(self._cbuf, (w, h), interpolation=cv2.INTER_AREA) if s > 1 else self._cbuf
        if self._distorted:
            mx, my = self._undistort_maps()
            img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if self.blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_px)
        if not self.color:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if self.noise_dn > 0:
            img = img + self._rng.normal(0.0, self.noise_dn, img.shape).astype(np.float32)
        image = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        truth = {"X_WC": self.X_WC.copy(), "X_WP": {b.name: np.asarray(b.X_WP, float).copy() for b in bodies},
                 "visible_fraction": visible}
        return RenderedFrame(image=image, stamp_ns=int(stamp_ns), truth=truth)

    # -- geometry -----------------------------------------------------------------------------------------------
    def _shade(self, n_W: np.ndarray) -> float:
        return self._lighting.ambient + self._lighting.diffuse * max(0.0, float(n_W @ self._light))

    def _draw_table(self, table: Table, X_CW: np.ndarray) -> None:
        (x0, x1), (y0, y1), z = table.extent_x, table.extent_y, table.z_m
        corners = np.array([[x0, y1, z], [x1, y1, z], [x1, y0, z], [x0, y0, z]])
        tex = table.texture
        if tex is None:
            tex = np.empty((1, 1, 3), np.uint8)
            tex[:] = np.asarray(table.color, np.uint8)
        self._draw_quad(tex, corners, X_CW, -1e-6, both_sides=True)

    def _draw_mesh(self, body: MeshBody, X_CW: np.ndarray) -> None:
        X_CP = X_CW @ np.asarray(body.X_WP, float)
        X_WP = np.asarray(body.X_WP, float)
        V_C = body.mesh.vertices @ X_CP[:3, :3].T + X_CP[:3, 3]
        N_C = body.mesh.face_normals @ X_CP[:3, :3].T
        N_W = body.mesh.face_normals @ X_WP[:3, :3].T
        color = np.asarray(body.color, np.float32)
        for f, n_C, n_W in zip(body.mesh.faces, N_C, N_W):
            tri = V_C[f]
            if n_C @ tri[0] >= 0.0:  # back face (watertight mesh): never visible
                continue
            self._draw_polygon(tri, n_C, color * self._shade(n_W), rel_tol=1e-6)

    def _plane_coeffs(self, n_C: np.ndarray, p_C: np.ndarray) -> np.ndarray | None:
        d = float(n_C @ p_C)
        if abs(d) < 1e-12:
            return None  # plane through the optical centre: seen edge-on
        return (n_C @ self._Kh_inv / d).astype(np.float32)

    def _raster(self, poly_C: np.ndarray, n_C: np.ndarray, rel_tol: float):
        """Depth-test a convex polygon (camera frame); return (y0, x0, pass mask) or None if nothing passes."""
        poly_C = _clip_near(poly_C)
        if len(poly_C) < 3:
            return None
        coef = self._plane_coeffs(n_C, poly_C[0])
        if coef is None:
            return None
        px = poly_C @ self._Kh.T
        px = px[:, :2] / px[:, 2:3]
        x0, y0 = np.floor(px.min(axis=0)).astype(int)
        x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 1
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, self._W), min(y1, self._H)
        if x1 <= x0 or y1 <= y0:
            return None
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        pts = np.round((px - (x0, y0)) * 16.0).astype(np.int32)
        cv2.fillConvexPoly(mask, pts, 1, lineType=cv2.LINE_8, shift=4)
        invz = coef[0] * self._u[:, x0:x1] + coef[1] * self._v[y0:y1] + coef[2]
        zb = self._zbuf[y0:y1, x0:x1]
        ok = (mask > 0) & (invz > zb * (1.0 + rel_tol))
        zb[ok] = invz[ok]
        return y0, x0, ok, int(mask.sum())

    def _draw_polygon(self, poly_C: np.ndarray, n_C: np.ndarray, color: np.ndarray, rel_tol: float) -> None:
        r = self._raster(poly_C, n_C, rel_tol)
        if r is None:
            return
        y0, x0, ok, _ = r
        np.copyto(self._cbuf[y0:y0 + ok.shape[0], x0:x0 + ok.shape[1]], color, where=ok[..., None])

    def _draw_quad(self, texture: np.ndarray, corners: np.ndarray, X_CF: np.ndarray, rel_tol: float,
                   both_sides: bool = False) -> float:
        """Draw a textured quad with corners (4, 3) in frame F; return the fraction of its pixels that are visible."""
        corners = np.asarray(corners, float)
        c_C = corners @ X_CF[:3, :3].T + X_CF[:3, 3]
        ex, ey = c_C[1] - c_C[0], c_C[3] - c_C[0]
        n_C = np.cross(ex, ey)  # texture x right, y down -> normal points away from the viewer of the texture
        n_C = -n_C / np.linalg.norm(n_C)
        if n_C @ c_C[0] >= 0.0:
            if not both_sides:
                return 0.0
            n_C = -n_C
        r = self._raster(c_C, n_C, rel_tol)
        if r is None:
            return 0.0
        y0, x0, ok, n_total = r
        n_W = self.X_WC[:3, :3] @ n_C
        shade = np.float32(self._shade(n_W))
        cb = self._cbuf[y0:y0 + ok.shape[0], x0:x0 + ok.shape[1]]
        if texture.shape[:2] == (1, 1):  # flat colour: no warp needed
            np.copyto(cb, texture.reshape(-1)[-3:].astype(np.float32) * shade, where=ok[..., None])
            return float(ok.sum()) / max(n_total, 1)
        th, tw = texture.shape[:2]
        # homography texture px -> hi-res image px through the plane point c0 + a*ex + b*ey
        A = np.array([[1.0 / tw, 0.0, 0.5 / tw], [0.0, 1.0 / th, 0.5 / th], [0.0, 0.0, 1.0]])
        H = self._Kh @ np.column_stack([ex, ey, c_C[0]]) @ A
        H = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ H
        tex = texture if texture.ndim == 3 else cv2.cvtColor(texture, cv2.COLOR_GRAY2BGR)
        patch = cv2.warpPerspective(tex, H, (ok.shape[1], ok.shape[0]), flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_REPLICATE)
        np.copyto(cb, patch.astype(np.float32) * shade, where=ok[..., None])
        return float(ok.sum()) / max(n_total, 1)

    # -- distortion ---------------------------------------------------------------------------------------------
    def _margin_px(self) -> int:
        if not self._distorted:
            return 0
        if self._undistort_map is None:
            self._undistort_maps()
        return self._margin

    def _undistort_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """For each output (distorted) pixel, where it sits in the ideal image rendered with a margin."""
        if self._undistort_map is None:
            cam = self.camera
            u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
            pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
            und = cv2.undistortPoints(pts, cam.K, cam.dist, P=cam.K).reshape(cam.height, cam.width, 2)
            lo = min(und[..., 0].min(), und[..., 1].min())
            hi = max(und[..., 0].max() - cam.width, und[..., 1].max() - cam.height)
            self._margin = int(np.ceil(max(0.0, -lo, hi))) + 2
            self._undistort_map = ((und[..., 0] + self._margin).astype(np.float32),
                                   (und[..., 1] + self._margin).astype(np.float32))
        return self._undistort_map
