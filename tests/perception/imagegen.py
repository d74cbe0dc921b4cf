"""An independent image generator for perception robustness: demo-cell table scenes under camera conditions.

Independent of perception/synthetic.py: its own pinhole projection, painter's-order polygon fill of the part meshes
(cv2.fillConvexPoly at `SS`x supersampling), marker textures from cv2.aruco.generateImageMarker placed by their own
plane homography (cv2.getPerspectiveTransform + warpPerspective into a local window), area downsampling, then the
conditions (noise, motion blur, defocus, gamma, JPEG, lighting gradient, specular blobs, a hand occluder). It reads
the demo cell file with PyYAML and the meshes with trimesh, and imports nothing from perception/ or cell/.
Frames: W robot, C camera (z forward), P part, M marker (x right, y up, z out). Metres, radians, pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import trimesh
import yaml
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[2]
CELL = ROOT / "cell" / "assets" / "demo_cell.yaml"
SS = 4  # supersampling factor of the high-resolution drawing
CONDITIONS = ("clean", "noise", "motion_blur_6px", "defocus_2px", "gamma_2.2", "jpeg_q40", "gradient", "specular",
              "occluder", "combined")


def pose(xyz, rpy) -> np.ndarray:
    """4x4 pose from xyz (m) and extrinsic x-y-z roll-pitch-yaw (rad)."""
    X = np.eye(4)
    X[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    X[:3, 3] = xyz
    return X


@dataclass
class Marker:
    id: int
    size_m: float
    X_PM: np.ndarray


@dataclass
class DemoSetup:
    """The demo cell's camera (K, size, X_WC), table height, part meshes and marker layouts, read from the YAML."""

    K: np.ndarray
    width: int
    height: int
    X_WC: np.ndarray
    table_z: float
    meshes: dict[str, trimesh.Trimesh]
    markers: dict[str, list[Marker]]
    dictionary: cv2.aruco.Dictionary
    quiet_frac: float

    @classmethod
    def load(cls, path: Path = CELL) -> "DemoSetup":
        data = yaml.safe_load(Path(path).read_text())
        pc, sc = data["perception"], data["perception"]["synthetic"]
        X_WC = pose(sc["X_WC"]["xyz_m"], np.radians(sc["X_WC"]["rpy_deg"]))
        meshes, markers = {}, {}
        for name, part in data["parts"].items():
            m = trimesh.load(Path(path).parent / part["mesh"])
            m.apply_scale(0.001 if part.get("units", "m") == "mm" else 1.0)
            meshes[name] = m
            markers[name] = [Marker(int(k["id"]), float(k["size_m"]), pose(k["xyz_m"], np.radians(k["rpy_deg"])))
                             for k in part["markers"]]
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, pc["dictionary"]))
        return cls(np.array(sc["K"], float), int(sc["width"]), int(sc["height"]), X_WC,
                   float(data["table"]["height_m"]), meshes, markers, d, float(pc.get("quiet_zone_frac", 1 / 6)))


@dataclass
class Scene:
    """Parts at X_WP on the table and, after rendering, the projected corners of every marker facing the camera."""

    X_WP: dict[str, np.ndarray]
    marker_corners_px: dict[int, np.ndarray] = field(default_factory=dict)  # each facing marker's square (4, 2)
    occluded_ids: set[int] = field(default_factory=set)   # markers more than 10 % under the occluder

    def side_px(self, marker_id: int) -> float:
        """Mean projected side (px) of a facing marker's black square."""
        c = self.marker_corners_px[marker_id]
        return float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))


def _stable_pose_sets(setup: DemoSetup) -> dict[str, list[np.ndarray]]:
    """Per part, the stable poses X_TP used by random scenes: block upright or on a side; peg upright or on its side."""
    out = {}
    for name, mesh in setup.meshes.items():
        poses, _ = trimesh.poses.compute_stable_poses(mesh)
        keep = []
        for X in poses:
            z = X[:3, 2]   # part z axis in the table frame
            upright = z[2] > 0.999
            on_side = abs(z[2]) < 1e-6
            if upright or (on_side and (name == "block" or abs(X[2, 3] - 0.03) < 1e-3)):
                keep.append(X)
        out[name] = keep
    return out


class ImageGenerator:
    """Random demo table scenes and their images under the named conditions (seeded, reproducible)."""

    def __init__(self, setup: DemoSetup | None = None) -> None:
        self.setup = setup or DemoSetup.load()
        self.stable = _stable_pose_sets(self.setup)
        s = self.setup
        self.K_hi = s.K.copy()
        self.K_hi[:2, :2] *= SS
        self.K_hi[:2, 2] = s.K[:2, 2] * SS + (SS - 1) / 2.0   # pixel centres of the fine grid
        self._tex = {}

    # -- scenes -------------------------------------------------------------------------------------------------
    def random_scene(self, rng: np.random.Generator) -> Scene:
        """Block and peg at random non-overlapping spots in the camera's view of the table, random yaw and placement."""
        s = self.setup
        while True:
            X_WP = {}
            spots = [(rng.uniform(0.32, 0.52), rng.uniform(-0.25, -0.06)),
                     (rng.uniform(0.32, 0.52), rng.uniform(0.06, 0.25))]
            rng.shuffle(spots)
            for name, (x, y) in zip(("block", "peg"), spots):
                X_TP = self.stable[name][rng.integers(len(self.stable[name]))]
                X_WP[name] = pose([x, y, s.table_z], [0, 0, rng.uniform(-np.pi, np.pi)]) @ X_TP
            if np.linalg.norm(X_WP["block"][:2, 3] - X_WP["peg"][:2, 3]) > 0.11:
                return Scene(X_WP)

    # -- drawing ------------------------------------------------------------------------------------------------
    def _project_hi(self, p_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fine-grid pixels (N, 2) and depths (N,) of world points (N, 3)."""
        X_CW = np.linalg.inv(self.setup.X_WC)
        p_C = p_W @ X_CW[:3, :3].T + X_CW[:3, 3]
        uv = p_C @ self.K_hi.T
        return uv[:, :2] / uv[:, 2:3], p_C[:, 2]

    def _texture(self, marker_id: int) -> tuple[np.ndarray, float]:
        if marker_id not in self._tex:
            side = 240
            q = int(round(side * self.setup.quiet_frac))
            img = cv2.aruco.generateImageMarker(self.setup.dictionary, marker_id, side, borderBits=1)
            tex = cv2.copyMakeBorder(img, q, q, q, q, cv2.BORDER_CONSTANT, value=255).astype(np.float32) / 255.0
            self._tex[marker_id] = (tex, (side + 2 * q) / side)
        return self._tex[marker_id]

    def _draw_marker(self, hi: np.ndarray, m: Marker, X_WP: np.ndarray, shade: float) -> np.ndarray:
        """Warp marker m onto the fine image; returns its black square's corners (4, 2) in final pixels."""
        tex, scale = self._texture(m.id)
        h = m.size_m / 2.0
        sq = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
        X_WM = X_WP @ m.X_PM
        uv_sq, _ = self._project_hi(sq @ X_WM[:3, :3].T + X_WM[:3, 3])
        uv, _ = self._project_hi((sq * scale) @ X_WM[:3, :3].T + X_WM[:3, 3])
        n = tex.shape[0]
        src = np.float32([[-0.5, -0.5], [n - 0.5, -0.5], [n - 0.5, n - 0.5], [-0.5, n - 0.5]])
        x0, y0 = np.floor(uv.min(axis=0)).astype(int) - 2
        x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + 2
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, hi.shape[1]), min(y1, hi.shape[0])
        if x1 > x0 and y1 > y0:
            H = cv2.getPerspectiveTransform(src, np.float32(uv - [x0, y0]))
            win = (x1 - x0, y1 - y0)
            t = cv2.warpPerspective(tex, H, win, flags=cv2.INTER_LINEAR, borderValue=0.0)
            a = cv2.warpPerspective(np.ones_like(tex), H, win, flags=cv2.INTER_LINEAR, borderValue=0.0)
            roi = hi[y0:y1, x0:x1]
            roi[:] = roi * (1 - a) + shade * t * a
        return (uv_sq - (SS - 1) / 2.0) / SS

    def render_linear(self, scene: Scene) -> np.ndarray:
        """The scene in linear light (float32 HxW, 0..1) at the camera's resolution, before any condition."""
        s = self.setup
        hi = np.empty((s.height * SS, s.width * SS), np.float32)
        yy = np.linspace(0, 1, hi.shape[0], dtype=np.float32)[:, None]
        hi[:] = 0.30 + 0.04 * np.sin(40 * yy)   # a table with faint stripes
        light = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])
        eye = s.X_WC[:3, 3]
        scene.marker_corners_px.clear()
        order = sorted(scene.X_WP, key=lambda n: -np.linalg.norm(scene.X_WP[n][:3, 3] - eye))
        for name in order:                  # far part first: the near one paints over it
            X = scene.X_WP[name]
            mesh = s.meshes[name]
            v_W = mesh.vertices @ X[:3, :3].T + X[:3, 3]
            n_W = mesh.face_normals @ X[:3, :3].T
            c_W = v_W[mesh.faces].mean(axis=1)
            facing = np.einsum("ij,ij->i", n_W, eye - c_W) > 0
            uv, z = self._project_hi(v_W)
            faces = np.flatnonzero(facing)
            faces = faces[np.argsort(-z[mesh.faces[faces]].mean(axis=1))]
            for f in faces:
                shade = 0.35 + 0.5 * max(0.0, float(-n_W[f] @ light))
                cv2.fillConvexPoly(hi, np.round(uv[mesh.faces[f]] * 16).astype(np.int32), shade * 0.8,
                                   lineType=cv2.LINE_8, shift=4)
            for m in s.markers[name]:
                X_WM = X @ m.X_PM
                if (X_WM[:3, 2] @ (eye - X_WM[:3, 3])) > 0:
                    shade = 0.45 + 0.55 * max(0.0, float(-X_WM[:3, 2] @ light))
                    scene.marker_corners_px[m.id] = self._draw_marker(hi, m, X, min(shade, 1.0))
        return cv2.resize(hi, (s.width, s.height), interpolation=cv2.INTER_AREA)

    # -- conditions -----------------------------------------------------------------------------------------------
    def _part_box_px(self, scene: Scene, part: str) -> tuple[np.ndarray, float]:
        """Image centre (2,) and radius (px) of a part."""
        X = scene.X_WP[part]
        v = self.setup.meshes[part].vertices @ X[:3, :3].T + X[:3, 3]
        uv, _ = self._project_hi(v)
        uv = (uv - (SS - 1) / 2.0) / SS
        c = uv.mean(axis=0)
        return c, float(np.max(np.linalg.norm(uv - c, axis=1)))

    def occlude(self, lin: np.ndarray, scene: Scene, rng: np.random.Generator, part: str) -> np.ndarray:
        """A hand-sized (about 8 x 10 cm at the table, skin-toned) ellipse over one side of `part`."""
        c, r = self._part_box_px(scene, part)
        f = self.setup.K[0, 0]
        d = np.linalg.norm(scene.X_WP[part][:3, 3] - self.setup.X_WC[:3, 3])
        ax = (int(f * 0.04 / d), int(f * 0.05 / d))
        ang = rng.uniform(0, 2 * np.pi)
        centre = c + 0.9 * r * np.array([np.cos(ang), np.sin(ang)])   # over one side of the part
        mask = np.zeros(lin.shape, np.float32)
        cv2.ellipse(mask, (int(centre[0]), int(centre[1])), ax, np.degrees(ang), 0, 360, 1.0, -1, cv2.LINE_AA)
        for mid, c in scene.marker_corners_px.items():
            sq = np.zeros(lin.shape, np.uint8)
            cv2.fillConvexPoly(sq, np.round(c).astype(np.int32), 1)
            if (mask[sq > 0] > 0.5).mean() > 0.1:
                scene.occluded_ids.add(mid)
        return lin * (1 - mask) + 0.55 * mask

    def jpeg(self, lin: np.ndarray, condition: str, rng: np.random.Generator, scene: Scene | None = None,
             occluded_part: str = "block") -> bytes:
        """The JPEG bytes a camera would send of a linear rendering under one condition (quality 92 unless the
        condition sets it), like the recordings' CompressedImage."""
        img = lin.astype(np.float32)
        gamma, noise, jpeg = 1.0, 2.0, 92
        if condition == "noise":
            noise = 8.0
        elif condition == "motion_blur_6px":
            img = motion_blur(img, 6.0, rng.uniform(0, np.pi))
        elif condition == "defocus_2px":
            img = defocus(img, 2.0)
        elif condition == "gamma_2.2":
            gamma = 2.2
        elif condition == "jpeg_q40":
            jpeg = 40
        elif condition == "gradient":
            h, w = img.shape
            a = rng.uniform(0, 2 * np.pi)
            u = (np.cos(a) * np.arange(w)[None, :] / w + np.sin(a) * np.arange(h)[:, None] / h)
            u = (u - u.min()) / (u.max() - u.min())
            img = img * (0.3 + 0.9 * u).astype(np.float32)
        elif condition == "specular":
            img = specular(img, rng, scene, self)
        elif condition == "occluder":
            img = self.occlude(img, scene, rng, occluded_part)
        elif condition == "combined":
            img = motion_blur(img, 2.5, rng.uniform(0, np.pi))
            img = defocus(img, 1.0)
            gamma, noise, jpeg = 2.2, 4.0, 70
        elif condition != "clean":
            raise ValueError(f"unknown condition {condition!r}; valid: {', '.join(CONDITIONS)}")
        img = cv2.GaussianBlur(img, (0, 0), 0.5)        # optics + sensor
        img = np.clip(img, 0, 1) ** (1.0 / gamma)
        out = np.clip(img * 255 + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)
        _, buf = cv2.imencode(".jpg", cv2.cvtColor(out, cv2.COLOR_GRAY2BGR), [cv2.IMWRITE_JPEG_QUALITY, jpeg])
        return buf.tobytes()


def motion_blur(img: np.ndarray, length_px: float, angle_rad: float) -> np.ndarray:
    """Linear motion blur of `length_px` along `angle_rad`."""
    n = int(np.ceil(length_px)) | 1
    k = np.zeros((n * 4 + 1, n * 4 + 1), np.float32)
    c = 2 * n
    d = np.array([np.cos(angle_rad), np.sin(angle_rad)]) * length_px * 2
    cv2.line(k, (int(round(c - d[0])), int(round(c - d[1]))), (int(round(c + d[0])), int(round(c + d[1]))), 1.0, 1,
             cv2.LINE_AA)
    k = cv2.resize(k, (n + 2, n + 2), interpolation=cv2.INTER_AREA)
    return cv2.filter2D(img, -1, k / k.sum())


def defocus(img: np.ndarray, radius_px: float) -> np.ndarray:
    """Defocus: convolution with a uniform disc of `radius_px`."""
    r = int(np.ceil(radius_px))
    s = 8
    yy, xx = np.mgrid[-(r + 1) * s:(r + 1) * s + 1, -(r + 1) * s:(r + 1) * s + 1] / s
    disc = (np.hypot(xx, yy) <= radius_px).astype(np.float32)
    k = cv2.resize(disc, (2 * r + 3, 2 * r + 3), interpolation=cv2.INTER_AREA)
    return cv2.filter2D(img, -1, k / k.sum())


def specular(img: np.ndarray, rng: np.random.Generator, scene: Scene | None, gen: ImageGenerator) -> np.ndarray:
    """Two or three saturated glare blobs (Gaussian, 6-14 px), one on each part."""
    out = img.copy()
    h, w = img.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    centres = []
    if scene is not None:
        for part in scene.X_WP:
            c, r = gen._part_box_px(scene, part)
            centres.append(c + rng.uniform(-0.5, 0.5, 2) * r)
    centres.append(np.array([rng.uniform(0, w), rng.uniform(0, h)]))
    for c in centres:
        s = rng.uniform(6, 14)
        x0, x1 = int(max(c[0] - 4 * s, 0)), int(min(c[0] + 4 * s, w))
        y0, y1 = int(max(c[1] - 4 * s, 0)), int(min(c[1] + 4 * s, h))
        if x1 <= x0 or y1 <= y0:
            continue
        g = np.exp(-((xx[y0:y1, x0:x1] - c[0]) ** 2 + (yy[y0:y1, x0:x1] - c[1]) ** 2) / (2 * s * s))
        out[y0:y1, x0:x1] += 1.2 * g
    return out
