"""Part poses from ArUco markers: joint PnP over a part's markers, IPPE ambiguity checks, fusion, table snap.

Frames: C camera (z forward), P part, M marker (x right, y up, z out of the marker, OpenCV corner order), W robot,
T table (z up, origin on the table top). Lengths in metres, reprojection errors in pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from calibration.camera import CameraModel
from perception.errors import PerceptionError
from perception.markers import Detection, marker_corners_M


@dataclass(frozen=True)
class MarkerSpec:
    """One marker on a part: its id, black-square side size_m and pose X_PM in the part frame."""

    id: int
    size_m: float
    X_PM: np.ndarray

    def corners_P(self) -> np.ndarray:
        """The four marker corners (4, 3) in the part frame, OpenCV order TL, TR, BR, BL."""
        return marker_corners_M(self.size_m) @ self.X_PM[:3, :3].T + self.X_PM[:3, 3]


@dataclass(frozen=True)
class PartMarkers:
    """A part's marker layout."""

    part: str
    markers: tuple[MarkerSpec, ...]

    def by_id(self) -> dict[int, MarkerSpec]:
        """Marker specs keyed by id."""
        return {m.id: m for m in self.markers}


@dataclass(frozen=True)
class EstimatorConfig:
    """Acceptance thresholds: marker size, reprojection and IPPE ambiguity (pixels)."""

    min_side_px: float = 12.0
    max_reproj_px: float = 1.5
    outlier_px: float = 1.0
    consensus_px: float = 5.0
    ambiguity_ratio: float = 3.0
    ambiguity_floor_px: float = 0.5


@dataclass
class PartPose:
    """A part's pose X_CP (camera frame) or the reason it was not found; spread is 1-sigma (m, rad)."""

    part: str
    found: bool
    reason: str = ""
    X_CP: np.ndarray | None = None
    marker_ids: list[int] = field(default_factory=list)
    reproj_px: dict[int, float] = field(default_factory=dict)
    rejected: dict[int, str] = field(default_factory=dict)
    ambiguous: bool = False
    sigma_t_m: float = float("nan")
    sigma_r_rad: float = float("nan")
    alternative_X_CP: np.ndarray | None = None  # the second (flipped) solution when one exists
    obj_P: np.ndarray = field(default_factory=lambda: np.empty((0, 3)), repr=False)  # corners used, part frame
    img_px: np.ndarray = field(default_factory=lambda: np.empty((0, 2)), repr=False)  # their detections


def pose_from_xyz_rpy(xyz_m, rpy_rad) -> np.ndarray:
    """4x4 pose from a translation (m) and fixed-axis roll-pitch-yaw (rad), R = Rz Ry Rx."""
    X = np.eye(4)
    X[:3, :3] = Rotation.from_euler("xyz", np.asarray(rpy_rad, float)).as_matrix()
    X[:3, 3] = np.asarray(xyz_m, float)
    return X


_ZERO3 = np.zeros(3)


def _pose(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3))[0]
    X[:3, 3] = np.asarray(tvec, np.float64).reshape(3)
    return X


def _rvec_tvec(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return cv2.Rodrigues(X[:3, :3])[0].reshape(3), X[:3, 3].copy()


def _rms(e: np.ndarray) -> float:
    return math.sqrt(float(e @ e) / len(e))


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (rad) of the rotation between two rotation matrices."""
    c = (float(np.sum(R_a * R_b)) - 1.0) / 2.0  # trace(R_a^T R_b) without the product
    return math.acos(min(1.0, max(-1.0, c)))


def pose_error(X_a: np.ndarray, X_b: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) between two poses."""
    return float(np.linalg.norm(X_a[:3, 3] - X_b[:3, 3])), math.degrees(rotation_angle(X_a[:3, :3], X_b[:3, :3]))


class PartPoseEstimator:
    """Estimates part poses in the camera frame from marker detections, given each part's layout."""

    def __init__(self, layouts: list[PartMarkers], camera: CameraModel,
                 config: EstimatorConfig = EstimatorConfig()) -> None:
        ids = [m.id for lay in layouts for m in lay.markers]
        if len(ids) != len(set(ids)):
            raise PerceptionError(f"marker ids must be unique across parts; got {sorted(ids)}")
        self.layouts = {lay.part: lay for lay in layouts}
        self.camera = camera
        self.config = config
        self._owner = {m.id: lay.part for lay in layouts for m in lay.markers}
        # per marker id: corners in M and in P, and X_MP (fixed by the layout, so computed once)
        self._geometry = {m.id: (marker_corners_M(m.size_m), m.corners_P(), np.linalg.inv(m.X_PM))
                          for lay in layouts for m in lay.markers}

    def wanted_ids(self) -> list[set[int]]:
        """The marker ids of each part, one set per part (the detector's second-pass trigger)."""
        return [{m.id for m in lay.markers} for lay in self.layouts.values()]

    def unknown_ids(self, detections: list[Detection]) -> list[int]:
        """Detected ids that belong to no part's layout."""
        return sorted({d.marker_id for d in detections if d.marker_id not in self._owner})

    def estimate(self, detections: list[Detection]) -> dict[str, PartPose]:
        """Pose (or the reason for none) of every part in the layouts, from one frame's detections."""
        out = {}
        for part, lay in self.layouts.items():
            mine = [d for d in detections if self._owner.get(d.marker_id) == part]
            out[part] = self._estimate_part(lay, mine, detections)
        return out

    def _reproj(self, X_CP: np.ndarray, obj: np.ndarray, img: np.ndarray) -> np.ndarray:
        """Per-point reprojection distance (pixels) of obj (N, 3, frame P) under X_CP (4, 4), or under each of a
        stack of poses (C, 4, 4) at once: (N,) or (C, N)."""
        p_C = obj @ np.swapaxes(X_CP[..., :3, :3], -1, -2) + X_CP[..., None, :3, 3]
        p, _ = cv2.projectPoints(p_C.reshape(-1, 3), _ZERO3, _ZERO3, self.camera.K, self.camera.dist)
        return np.linalg.norm(p.reshape(p_C.shape[:-1] + (2,)) - img, axis=-1)

    def _refine(self, X0: np.ndarray, obj: np.ndarray, img: np.ndarray) -> np.ndarray:
        r, t = _rvec_tvec(X0)
        r, t = cv2.solvePnPRefineLM(obj, img, self.camera.K, self.camera.dist, r.reshape(3, 1), t.reshape(3, 1))
        return _pose(r, t)

    def _estimate_part(self, lay: PartMarkers, mine: list[Detection], all_dets: list[Detection]) -> PartPose:
        cfg = self.config
        specs = lay.by_id()
        expected = sorted(specs)
        if not mine:
            seen = sorted({d.marker_id for d in all_dets})
            return PartPose(lay.part, False, f"no marker of part {lay.part!r} visible (its ids {expected}; "
                                             f"ids seen: {seen or 'none'})")
        rejected: dict[int, str] = {}
        usable = []
        for d in mine:
            if d.side_px < cfg.min_side_px:
                rejected[d.marker_id] = f"{d.side_px:.1f} px across, need >= {cfg.min_side_px:.0f} px"
            else:
                usable.append(d)
        if not usable:
            return PartPose(lay.part, False, f"markers of part {lay.part!r} too small for a reliable pose: "
                            + "; ".join(f"id {i} {r}" for i, r in rejected.items()), rejected=rejected)
        # candidates: both IPPE solutions of every marker, mapped to the part frame
        cands = []
        for d in usable:
            corners_M, _, X_MP = self._geometry[d.marker_id]
            n, rvecs, tvecs, _ = cv2.solvePnPGeneric(corners_M, d.corners_px, self.camera.K, self.camera.dist,
                                                     flags=cv2.SOLVEPNP_IPPE_SQUARE)
            for k in range(n):
                cands.append(_pose(rvecs[k], tvecs[k]) @ X_MP)
        obj_all = np.concatenate([self._geometry[d.marker_id][1] for d in usable])
        img_all = np.concatenate([d.corners_px for d in usable])

        def marker_rms(X: np.ndarray) -> np.ndarray:
            e = self._reproj(X, obj_all, img_all)
            e = e.reshape(e.shape[:-1] + (-1, 4))  # per marker: its four corners
            return np.sqrt(np.einsum("...k,...k->...", e, e) / 4.0)

        # consensus: the candidate most markers agree with (loose, single-marker poses are noisy), then a joint
        # fit on those markers and a tight re-check of every marker against the joint pose
        scores = marker_rms(np.array(cands))
        agree, mean_rms = np.sum(scores < cfg.consensus_px, axis=1), np.mean(scores, axis=1)
        best = max(range(len(cands)), key=lambda i: (int(agree[i]), -float(mean_rms[i])))
        inl = scores[best] < cfg.consensus_px
        for _ in range(2):
            pts = np.repeat(inl, 4)
            sols = self._solutions(cands, obj_all[pts], img_all[pts])
            per_all = marker_rms(sols[0][0])
            new_inl = per_all <= max(cfg.outlier_px, 3.0 * float(np.median(per_all[inl])))
            if not new_inl.any() or (new_inl == inl).all():
                break
            inl = new_inl
        for i in np.flatnonzero(~inl):
            rejected[usable[i].marker_id] = f"disagrees with the other markers ({per_all[i]:.2f} px reprojection error)"
        # a marker damaged by glare, an occluder or blocking can spoil a joint fit the others agree on: drop the
        # worst one while the fit is over the limit and others remain
        X, err = sols[0]
        while _rms(err) > cfg.max_reproj_px and inl.sum() > 1:
            worst = int(np.flatnonzero(inl)[np.argmax(per_all[inl])])
            trial = inl.copy()
            trial[worst] = False
            pts = np.repeat(trial, 4)
            trial_sols = self._solutions(cands, obj_all[pts], img_all[pts])
            if not trial_sols:
                break
            rejected[usable[worst].marker_id] = (f"spoils the joint fit of the others ({per_all[worst]:.2f} px "
                                                 f"reprojection error)")
            inl, sols = trial, trial_sols
            X, err = sols[0]
            per_all = marker_rms(X)
        usable = [d for d, k in zip(usable, inl) if k]
        pts = np.repeat(inl, 4)
        obj, img = obj_all[pts], img_all[pts]
        per = {d.marker_id: float(per_all[i]) for i, d in zip(np.flatnonzero(inl), usable)}
        rms = _rms(err)
        ids = [d.marker_id for d in usable]
        if rms > cfg.max_reproj_px:
            return PartPose(lay.part, False, f"pose of part {lay.part!r} does not fit its markers {ids}: "
                            f"{rms:.2f} px rms reprojection, limit {cfg.max_reproj_px} px", rejected=rejected)
        pose = PartPose(lay.part, True, "", X, ids, per, rejected, obj_P=obj, img_px=img)
        if len(sols) > 1:
            pose.alternative_X_CP = sols[1][0]
            rms2 = _rms(sols[1][1])
            if rms2 < max(cfg.ambiguity_ratio * rms, cfg.ambiguity_floor_px):
                tilt = np.degrees(rotation_angle(X[:3, :3], sols[1][0][:3, :3]))
                pose.found, pose.ambiguous = False, True
                pose.reason = (f"pose of part {lay.part!r} is ambiguous (IPPE two-fold): the flipped solution, "
                               f"{tilt:.0f} deg away, fits markers {ids} almost as well ({rms2:.2f} vs {rms:.2f} px); "
                               f"need more or larger markers in view")
        pose.sigma_t_m, pose.sigma_r_rad = self._spread(X, obj, max(rms, 0.1))
        return pose

    def _solutions(self, cands: list[np.ndarray], obj: np.ndarray, img: np.ndarray):
        """Distinct LM-refined solutions [(X_CP, per-point error)], best first (distinct: > 5 deg apart)."""
        e = self._reproj(np.array(cands), obj, img)
        mse = np.einsum("ij,ij->i", e, e) / e.shape[1]
        scored = [cands[i] for i in sorted(range(len(cands)), key=lambda i: float(mse[i]))]
        sols: list[tuple[np.ndarray, np.ndarray]] = []
        for X0 in scored:
            if X0[2, 3] <= 0 or any(rotation_angle(X0[:3, :3], S[:3, :3]) < np.radians(5.0) for S, _ in sols):
                continue
            X = self._refine(X0, obj, img)
            if any(rotation_angle(X[:3, :3], S[:3, :3]) < np.radians(5.0) for S, _ in sols):
                continue
            sols.append((X, self._reproj(X, obj, img)))
            if len(sols) == 2:
                break
        sols.sort(key=lambda s: _rms(s[1]))
        return sols

    def _spread(self, X: np.ndarray, obj: np.ndarray, sigma_px: float) -> tuple[float, float]:
        """1-sigma translation (m) and rotation (rad) spread from the reprojection Jacobian."""
        r, t = _rvec_tvec(X)
        _, J = cv2.projectPoints(obj, r, t, self.camera.K, self.camera.dist)
        JtJ = J[:, :6].T @ J[:, :6]
        try:
            cov = sigma_px ** 2 * np.linalg.inv(JtJ)
        except np.linalg.LinAlgError:
            return float("inf"), float("inf")
        return float(np.sqrt(np.trace(cov[3:, 3:]))), float(np.sqrt(np.trace(cov[:3, :3])))


@dataclass
class FusedPose:
    """A robust SE(3) mean of several pose estimates; spreads are the inliers' RMS deviations (m, rad)."""

    X: np.ndarray
    n_used: int
    n_total: int
    spread_t_m: float
    spread_r_rad: float
    inliers: np.ndarray


def fuse_poses(X: np.ndarray, max_dev_t_m: float = 0.005, max_dev_r_rad: float = np.radians(3.0)) -> FusedPose:
    """Robust mean of poses (N, 4, 4): median start, reject > 3 MAD (and beyond the limits), mean of the rest."""
    X = np.asarray(X, np.float64).reshape(-1, 4, 4)
    if len(X) == 0:
        raise PerceptionError("cannot fuse zero poses; need at least one estimate")
    rots = Rotation.from_matrix(X[:, :3, :3])
    t = X[:, :3, 3]
    t_c, R_c = np.median(t, axis=0), rots.mean()
    inl = np.ones(len(X), bool)
    for _ in range(3):
        dt = np.linalg.norm(t - t_c, axis=1)
        dr = (R_c.inv() * rots).magnitude()
        lim_t = min(max(3.0 * 1.4826 * np.median(dt), 2e-4), max_dev_t_m)
        lim_r = min(max(3.0 * 1.4826 * np.median(dr), np.radians(0.05)), max_dev_r_rad)
        inl = (dt <= lim_t) & (dr <= lim_r)
        if not inl.any():
            inl = dt <= np.median(dt)
        t_c, R_c = t[inl].mean(axis=0), rots[inl].mean()
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R_c.as_matrix(), t_c
    dt = np.linalg.norm(t[inl] - t_c, axis=1)
    dr = (R_c.inv() * rots[inl]).magnitude()
    return FusedPose(out, int(inl.sum()), len(X), float(np.sqrt(np.mean(dt ** 2))),
                     float(np.sqrt(np.mean(dr ** 2))), inl)


@dataclass
class TablePose:
    """A part snapped onto the table: X_WP from placement X_TP[placement] with vision's x, y (m) and yaw (rad)."""

    part: str
    found: bool
    reason: str = ""
    X_WP: np.ndarray | None = None
    placement: int = -1
    x_m: float = float("nan")
    y_m: float = float("nan")
    yaw_rad: float = float("nan")
    tilt_residual_rad: float = float("nan")
    height_residual_m: float = float("nan")
    reproj_px: float = float("nan")


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _nearest_placement(X_TP: np.ndarray, placements: np.ndarray) -> tuple[int, float, float]:
    """(index, yaw, residual tilt) of the placement R_z(yaw) @ X_k nearest in rotation to X_TP."""
    M = X_TP[:3, :3] @ np.transpose(placements[:, :3, :3], (0, 2, 1))  # = R_z(yaw) when resting exactly in k
    yaw = np.arctan2(M[:, 1, 0] - M[:, 0, 1], M[:, 0, 0] + M[:, 1, 1])
    # angle between R_z(yaw) and M: trace(R_z(yaw)^T M) = cos(yaw) (M00 + M11) + sin(yaw) (M10 - M01) + M22
    tr = np.cos(yaw) * (M[:, 0, 0] + M[:, 1, 1]) + np.sin(yaw) * (M[:, 1, 0] - M[:, 0, 1]) + M[:, 2, 2]
    tilt = np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))
    k = int(np.argmin(tilt))
    return k, float(yaw[k]), float(tilt[k])


def _soft_l1_gauss_newton(fun_jac, q0: np.ndarray, f_scale: float, step_tol: np.ndarray,
                          max_iter: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Minimise sum of soft-L1(r_i) (scale f_scale) by reweighted Gauss-Newton with step halving, until every
    |step| is below step_tol; returns (q, residuals)."""

    def cost(r: np.ndarray) -> float:
        return float(np.sum(np.sqrt(1.0 + (r / f_scale) ** 2) - 1.0))

    q = np.asarray(q0, np.float64)
    r, J = fun_jac(q)
    c = cost(r)
    for _ in range(max_iter):
        w = 1.0 / np.sqrt(1.0 + (r / f_scale) ** 2)  # the loss's derivative: weights of the reweighted problem
        Jw = J * w[:, None]
        try:
            step = -np.linalg.solve(Jw.T @ J, Jw.T @ r)
        except np.linalg.LinAlgError:
            break
        for _ in range(20):
            r_new, J_new = fun_jac(q + step)
            c_new = cost(r_new)
            if c_new <= c:
                break
            step = 0.5 * step
        else:
            break
        q, r, J, c = q + step, r_new, J_new, c_new
        if np.all(np.abs(step) < step_tol):
            break
    return q, r


def snap_to_table(pose: PartPose, camera: CameraModel, X_WC: np.ndarray, X_WT: np.ndarray,
                  placements_X_TP: np.ndarray, max_tilt_rad: float = np.radians(12.0),
                  max_height_m: float = 0.04, max_reproj_px: float = 1.5,
                  same_pose_m: float = 0.003, same_yaw_rad: float = np.radians(2.0)) -> TablePose:
    """Snap a part lying on the table (frame T, z up) to its nearest stable placement; fit x, y, yaw to the pixels.

    The placements (K, 4, 4) put the part on z = 0 of T. Each IPPE solution (the pose and its flipped alternative)
    seeds a fit of x, y, yaw over every used marker corner with height and tilt exact: its nearest placement within
    `max_tilt_rad` and `max_height_m` (a small marker's depth is its least certain coordinate, so the seed is moved
    along its viewing ray onto the placement's height). A fit is accepted within `max_reproj_px` rms. When two
    solutions rest on the table as different poses with similar fits the part is refused as ambiguous. A refusal
    names the first cause: the estimator's reason (e.g. an ambiguous marker) before the table's.
    """
    placements = np.asarray(placements_X_TP, np.float64).reshape(-1, 4, 4)
    if len(placements) == 0:
        raise PerceptionError(f"part {pose.part!r}: need at least one stable placement X_TP to snap to the table")
    if pose.X_CP is None:
        return TablePose(pose.part, False, pose.reason)
    X_TC = np.linalg.inv(X_WT) @ X_WC
    X_CT = np.linalg.inv(X_TC)
    c_T = X_TC[:3, 3]

    def X_TP_of(q: np.ndarray, k: int) -> np.ndarray:
        X = np.eye(4)
        X[:3, :3], X[:3, 3] = _rz(q[2]), (q[0], q[1], 0.0)
        return X @ placements[k]

    R_CT, t_CT = X_CT[:3, :3], X_CT[:3, 3]
    zero = np.zeros(3)

    def project(q: np.ndarray, v0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel residuals (2N,) and their Jacobian (2N, 3) in q = (x, y, yaw); v0: corners in placement k's T."""
        v = v0 @ _rz(q[2]).T
        p_C = (v + (q[0], q[1], 0.0)) @ R_CT.T + t_CT
        p, J = cv2.projectPoints(p_C, zero, zero, camera.K, camera.dist)
        A = J[:, 3:6].reshape(-1, 2, 3)  # d pixel / d p_C: the Jacobian in tvec at rvec = tvec = 0
        dp_C = np.empty((len(v), 3, 3))  # d p_C / d (x, y, yaw), per point
        dp_C[:, :, :2] = R_CT[:, :2]
        dp_C[:, :, 2] = (v[:, :2] @ np.array([[0.0, 1.0], [-1.0, 0.0]])) @ R_CT[:, :2].T  # R_CT (-v_y, v_x, 0)
        return (p.reshape(-1, 2) - pose.img_px).ravel(), (A @ dp_C).reshape(-1, 3)

    hyps = [pose.X_CP] + ([pose.alternative_X_CP] if pose.alternative_X_CP is not None else [])
    results, misses = [], []
    for X_CP in hyps:
        X_TP = X_TC @ X_CP
        k, yaw, tilt = _nearest_placement(X_TP, placements)
        height = float(X_TP[2, 3] - placements[k][2, 3])
        if tilt > max_tilt_rad or abs(height) > max_height_m:
            misses.append((tilt, height, k))
            continue
        o = _rz(yaw) @ placements[k][:3, 3]       # the placement's origin offset, turned by yaw
        p = X_TP[:3, 3]
        p = c_T + (p - c_T) * (placements[k][2, 3] - c_T[2]) / (p[2] - c_T[2]) if abs(p[2] - c_T[2]) > 1e-6 else p
        q0 = np.array([p[0] - o[0], p[1] - o[1], yaw])
        # soft-L1 beyond 0.5 px: a few corners damaged by glare or blur do not pull the pose
        v0 = pose.obj_P @ placements[k][:3, :3].T + placements[k][:3, 3]
        q, res = _soft_l1_gauss_newton(lambda q: project(q, v0), q0, 0.5, np.array([1e-6, 1e-6, 1e-5]))
        rms = float(np.sqrt(np.mean(res ** 2)))
        results.append((rms, q, k, tilt, height))
    first = f"{pose.reason}; " if not pose.found and pose.reason else ""
    if not results:
        tilt, height, k = min(misses)
        return TablePose(pose.part, False,
                         f"{first}part {pose.part!r} is not lying on the table: {np.degrees(tilt):.1f} deg from its "
                         f"nearest stable placement ({k}) and {1000 * height:.1f} mm off its height; limits "
                         f"{np.degrees(max_tilt_rad):.0f} deg, {1000 * max_height_m:.0f} mm")
    results.sort(key=lambda r: r[0])
    rms, q, k, tilt, height = results[0]
    if rms > max_reproj_px:
        return TablePose(pose.part, False, f"{first}part {pose.part!r} resting on the table in placement {k} does not "
                         f"fit its markers {pose.marker_ids}: {rms:.2f} px rms, limit {max_reproj_px} px")
    for rms2, q2, k2, _, _ in results[1:]:
        if rms2 >= max(2.0 * rms, 0.3):
            continue
        dyaw = abs((q2[2] - q[2] + np.pi) % (2 * np.pi) - np.pi)
        if k2 != k or np.hypot(*(q2[:2] - q[:2])) > same_pose_m or dyaw > same_yaw_rad:
            return TablePose(pose.part, False, f"{first}part {pose.part!r} is ambiguous on the table: placements "
                             f"{k} and {k2} ({np.degrees(dyaw):.0f} deg apart in yaw) fit its markers "
                             f"{pose.marker_ids} alike ({rms:.2f} vs {rms2:.2f} px)")
    X_WP = X_WT @ X_TP_of(q, k)
    return TablePose(pose.part, True, "", X_WP, k, float(q[0]), float(q[1]), float(q[2]), tilt, height, rms)
