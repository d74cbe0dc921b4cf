"""Peers measured in one process, interleaved: our motion planner vs pybullet-planning's BiRRT, our batched IK
vs pybullet's `calculateInverseKinematics` with restarts.

Scene (both sides): the Nextage box model from the repo URDF with the gripper boxes (jaws fully open) on each
hand, the table slab and a 5 x 5 x 30 cm pillar at (0.45, -0.15) m. pybullet loads a copy of the URDF with the
hands added as fixed links, with `p.URDF_USE_SELF_COLLISION`; the WAIST boxes (pybullet's base link, which
pybullet-planning's self-collision pairs leave out) are added as obstacles, with the table and the pillar. Its
self-collision pairs are the link pairs our collision world checks (the same model); it also checks every moving
link against the waist, table and pillar (ours skips J0 there), so it checks a little more, never less.

Motion: 30 right-arm queries between collision-free grasp-like configurations on both sides of the pillar,
alternating per query between ours (`plan_joint_motion` with the arm's roadmap of the static cell, built once
before the queries and reported apart; 15 mm planning margin, 1 s limit) and pybullet-planning's
`plan_joint_motion` (BiRRT via `random_restarts`: 2 restarts, 20 smoothing iterations, unlimited iterations,
self-collisions on, capped at 30 s per query so the benchmark ends). Every returned path is re-checked densely
(≤ 0.5° per joint between checked states) by BOTH collision checkers (ours at zero clearance, and pybullet's);
a path counts as a success only if both accept it.

IK: the same 1000 random-configuration targets and 1000 hand-down targets over the table for the right arm, in
batches of 100 alternating between ours (`BatchIK`, 5 restarts, exact hand orientation) and pybullet-planning's
`inverse_kinematics` (`calculateInverseKinematics` iterated until within 1 mm, ≤ 200 calls) on a copy of the robot
whose only movable joints are the right arm's, up to 1 + 5 attempts per target (the rest pose, then random
configurations).
Success for both: TCP within 1 mm and 1° of the target by pinocchio forward kinematics (checked against pybullet's
own forward kinematics at start-up), every joint inside its limits.

Needs pybullet (`pip install pybullet==3.2.7`, not a dependency of the project) and a checkout of
caelan/pybullet-planning at d536384 with caelan/motion-planners at 5632ff7 in its `motion/` folder, given by
`--peer-dir` or `PYBULLET_PLANNING_DIR`. Run: .venv/bin/python benchmarks/bench_peers.py [--queries 30]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
ASSETS = REPO / "cell" / "assets"
TARGETS = {"motion_ratio": 30.0, "ik_ratio": 8.0}
DENSE_STEP_RAD = math.radians(0.5)
PEER_TIME_CAP_S = 30.0
PILLAR_XYZ, PILLAR_SIZE = (0.45, -0.15, 0.0), (0.05, 0.05, 0.3)


def _rpy(R: np.ndarray) -> str:
    import warnings

    from scipy.spatial.transform import Rotation

    with warnings.catch_warnings():   # a gimbal-locked angle set still gives the same matrix
        warnings.simplefilter("ignore", UserWarning)
        return " ".join(f"{v:.12g}" for v in Rotation.from_matrix(R).as_euler("xyz"))


def _xyz(p: np.ndarray) -> str:
    return " ".join(f"{v:.9g}" for v in p)


def peer_urdf(robot, path: Path, pinned: tuple[str, ...] = ()) -> Path:
    """The repo URDF plus one fixed `<arm>_hand` link per arm at the TCP with the palm and finger boxes; the
    `pinned` joints (at 0 rad in the rest pose) become fixed joints."""
    text = (ASSETS / "nextage_open.urdf").read_text()
    for name in pinned:
        old = f'<joint name="{name}" type="revolute">'
        assert old in text, name
        text = text.replace(old, f'<joint name="{name}" type="fixed">')
    extra = []
    for arm in robot.arm_indices:
        frame = robot.model.frames[robot.tcp_frame[arm]]
        parent = robot.model.names[frame.parentJoint]
        parent_link = next(f.name for f in robot.model.frames
                           if f.parentJoint == frame.parentJoint and str(f.type) == "BODY")
        X = frame.placement.homogeneous
        boxes = "".join(
            f'<collision><origin xyz="{_xyz(X_GB[:3, 3])}" rpy="{_rpy(X_GB[:3, :3])}"/>'
            f'<geometry><box size="{_xyz(size)}"/></geometry></collision>'
            for _, X_GB, size in robot.gripper.boxes(robot.gripper.max_opening_m))
        extra.append(f'<link name="{arm.value}_hand"><inertial><mass value="0.1"/>'
                     f'<inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>{boxes}</link>'
                     f'<joint name="{arm.value}_hand_fixed" type="fixed"><parent link="{parent_link}"/>'
                     f'<child link="{arm.value}_hand"/><origin xyz="{_xyz(X[:3, 3])}" rpy="{_rpy(X[:3, :3])}"/>'
                     f'</joint>')
        assert parent  # the tip joint exists
    path.write_text(text.replace("</robot>", "\n".join(extra) + "\n</robot>"))
    return path


class PeerScene:
    """The pybullet side: robot, obstacles, the pybullet-planning functions, FK for the TCP."""

    def __init__(self, robot, world, q0: np.ndarray, peer_dir: Path, urdf: Path):
        import pybullet as p

        sys.path.insert(0, str(peer_dir))
        with contextlib.redirect_stdout(io.StringIO()):
            import pybullet_tools.utils as pu
        self.p, self.pu, self.robot = p, pu, robot
        self.cid = p.connect(p.DIRECT)
        pu.CLIENTS[self.cid] = None   # pybullet-planning's bookkeeping of the connection (no GUI)
        pu.set_client(self.cid)
        self.body = p.loadURDF(str(urdf), useFixedBase=True, flags=p.URDF_USE_SELF_COLLISION)
        self.joint_of = {p.getJointInfo(self.body, j)[1].decode(): j for j in range(p.getNumJoints(self.body))}
        self.link_of = {p.getJointInfo(self.body, j)[12].decode(): j for j in range(p.getNumJoints(self.body))}
        self.names = list(robot.joint_names)
        for name, value in zip(self.names, q0):
            p.resetJointState(self.body, self.joint_of[name], float(value))
        t = world.table
        (x0, x1), (y0, y1) = t.x_range_m, t.y_range_m
        self.obstacles = [
            pu.create_box(x1 - x0, y1 - y0, t.thickness_m),
            pu.create_box(*PILLAR_SIZE),
        ]
        pu.set_point(self.obstacles[0], ((x0 + x1) / 2, (y0 + y1) / 2, t.height_m - t.thickness_m / 2))
        pu.set_point(self.obstacles[1], PILLAR_XYZ)
        # pybullet-planning's self pairs leave the base link out: the WAIST boxes become obstacles
        import xml.etree.ElementTree as ET
        waist = ET.parse(urdf).getroot().find("link[@name='WAIST']")
        for col in waist.findall("collision"):
            size = [float(v) for v in col.find("geometry/box").get("size").split()]
            xyz = [float(v) for v in col.find("origin").get("xyz").split()]
            box = pu.create_box(*size)
            pu.set_point(box, xyz)
            self.obstacles.append(box)
        self.q0 = np.asarray(q0, float)

    def arm_joints(self, arm) -> list[int]:
        return [self.joint_of[n] for n in self.robot.arms[arm].joint_names]

    def disabled_pairs(self, world) -> set[tuple[int, int]]:
        """pybullet link pairs our collision world never checks (its pair rules and the overlaps at rest)."""
        from planner.collision import PairKind

        model, gm = self.robot.model, world.gmodel
        link_names = {g.gid: (f"{g.arm.value}_hand" if g.group.value == "gripper"
                              else model.frames[gm.geometryObjects[g.gid].parentFrame].name)
                      for g in world.geoms if g.group.value in ("torso", "arm", "gripper")}
        checked = set()
        for (a, b), kind in zip(world._pair_geoms, world.pair_kind):
            if kind is PairKind.ROBOT and a in link_names and b in link_names:
                checked.add(frozenset((link_names[a], link_names[b])))
        links = [n for n in self.link_of]
        out = set()
        for i, a in enumerate(links):
            for b in links[i + 1:]:
                if frozenset((a, b)) not in checked:
                    out.add((self.link_of[a], self.link_of[b]))
                    out.add((self.link_of[b], self.link_of[a]))
        return out

    def set_q(self, q: np.ndarray) -> None:
        for name, value in zip(self.names, q):
            self.p.resetJointState(self.body, self.joint_of[name], float(value))

    def tcp(self, arm) -> np.ndarray:
        st = self.p.getLinkState(self.body, self.link_of[f"{arm.value}_hand"], computeForwardKinematics=True)
        X = np.eye(4)
        X[:3, :3] = np.array(self.p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        X[:3, 3] = st[4]
        return X


def grasp_like(robot, ws, q0, arm, rng, n: int, y_range: tuple[float, float]) -> list[np.ndarray]:
    """n collision-free IK solutions with the TCP 8–15 cm over the table in the y band, yaw ±0.5 rad."""
    from scipy.spatial.transform import Rotation

    from planner.ik import solve_ik

    out = []
    for _ in range(40 * n):
        if len(out) == n:
            break
        X = robot.fk_tcp(arm, q0)
        X[:3, :3] = Rotation.from_euler("z", rng.uniform(-0.5, 0.5)).as_matrix() @ X[:3, :3]
        X[:3, 3] = [rng.uniform(0.3, 0.55), rng.uniform(*y_range), rng.uniform(-0.07, 0.0)]
        r = solve_ik(robot, arm, X, q0)
        if r.success[0] and not ws.in_collision(r.q[0]):
            out.append(r.q[0])
    return out


def dense(path: np.ndarray, step: float) -> np.ndarray:
    """Configurations along a joint path with ≤ step per joint between neighbours."""
    rows = [path[:1]]
    for a, b in zip(path[:-1], path[1:]):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
        rows.append(a + (np.arange(1, n + 1) / n)[:, None] * (b - a))
    return np.concatenate(rows)


def run_motion(robot, world, scene: PeerScene, q0, queries: int, seed: int) -> dict:
    """Interleaved motion queries; per side: times, successes, dense re-check failures."""
    from planner.motion import MotionOptions, configure_ompl, plan_joint_motion
    from planner.robot import Arm

    from planner.roadmap import RoadmapSettings, build_roadmap

    configure_ompl(seed)
    pu, arm = scene.pu, Arm.RIGHT
    ws, check_ws = world.workspace(), world.workspace()
    t = time.perf_counter()
    roadmap = build_roadmap(world.workspace(), arm, q0, RoadmapSettings(seed=seed))   # once per static cell
    roadmap_s = time.perf_counter() - t
    rng = np.random.default_rng(seed)
    a_side = grasp_like(robot, ws, q0, arm, rng, queries, (-0.40, -0.22))
    b_side = grasp_like(robot, ws, q0, arm, rng, queries, (-0.08, 0.05))
    joints = scene.arm_joints(arm)
    idx = robot.arm_indices[arm]
    disabled = scene.disabled_pairs(world)
    peer_collision = pu.get_collision_fn(scene.body, joints, scene.obstacles, [], True, disabled)

    def both_accept(full_path: np.ndarray) -> bool:
        for q in dense(full_path, DENSE_STEP_RAD):
            if check_ws.in_collision(q) or peer_collision(tuple(q[idx])):
                return False
        return bool(np.all(full_path >= robot.lower - 1e-9) and np.all(full_path <= robot.upper + 1e-9))

    out = {"ours": {"t": [], "ok": [], "rejected": 0, "methods": []}, "peer": {"t": [], "ok": [], "rejected": 0},
           "roadmap_s": roadmap_s}
    pairs = [(a, b) if k % 2 == 0 else (b, a) for k, (a, b) in enumerate(zip(a_side, b_side))]
    for k, (qa, qb) in enumerate(pairs):
        order = ("ours", "peer") if k % 2 == 0 else ("peer", "ours")   # alternate who goes first, too
        for side in order:
            if side == "ours":
                t = time.perf_counter()
                r = plan_joint_motion(ws, arm, qa, qb, MotionOptions(time_limit_s=1.0, seed=seed), roadmap)
                dt = time.perf_counter() - t
                path = r.path if r.ok else None
                out["ours"]["methods"].append(r.method)
            else:
                scene.set_q(qa)
                t = time.perf_counter()
                with contextlib.redirect_stdout(io.StringIO()):
                    res = pu.plan_joint_motion(scene.body, joints, tuple(qb[idx]), obstacles=scene.obstacles,
                                               self_collisions=True, disabled_collisions=disabled,
                                               max_iterations=math.inf, max_time=PEER_TIME_CAP_S)
                dt = time.perf_counter() - t
                path = None
                if res is not None:
                    path = np.broadcast_to(qa, (len(res), robot.nq)).copy()
                    path[:, idx] = np.asarray(res)
            good = path is not None and both_accept(path)
            out[side]["t"].append(dt)
            out[side]["ok"].append(good)
            out[side]["rejected"] += int(path is not None and not good)
    return out


def hand_down_targets(robot, arm, rng, n: int) -> np.ndarray:
    """TCP poses pointing straight down over the arm's half of the table, random yaw."""
    from scipy.spatial.transform import Rotation

    X = np.tile(np.eye(4), (n, 1, 1))
    down = np.diag([1.0, -1.0, -1.0])        # z_G along -z_W
    X[:, :3, :3] = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi, (n, 1))).as_matrix() @ down
    X[:, :3, 3] = np.c_[rng.uniform(0.25, 0.55, n), rng.uniform(-0.45, 0.1, n), rng.uniform(-0.13, 0.05, n)]
    return X


def ik_errors(robot, arm, q: np.ndarray, X: np.ndarray) -> tuple[float, float]:
    from scipy.spatial.transform import Rotation

    T = robot.fk_tcp(arm, q)
    return (float(np.linalg.norm(T[:3, 3] - X[:3, 3])),
            float(Rotation.from_matrix(T[:3, :3].T @ X[:3, :3]).magnitude()))


def run_ik(robot, scene: PeerScene, q0, n: int, seed: int, batch: int = 100) -> dict:
    """Interleaved batched IK; per target set and side: seconds per target and successes."""
    from planner.ik import BatchIK, IKOptions
    from planner.robot import Arm

    p, arm = scene.p, Arm.RIGHT
    rng = np.random.default_rng(seed + 1)
    idx = robot.arm_indices[arm]
    q_rand = np.broadcast_to(q0, (n, robot.nq)).copy()
    q_rand[:, idx] = rng.uniform(robot.lower[idx], robot.upper[idx], (n, len(idx)))
    sets = {"random": np.stack([robot.fk_tcp(arm, q) for q in q_rand]),
            "hand-down": hand_down_targets(robot, arm, rng, n)}
    ours = BatchIK(robot, arm, IKOptions(restarts=5, symmetric_hand=False, seed=seed))
    ours.solve(sets["random"][:1], q_base=q0)          # seed library built before the clock (cached per process)
    # pybullet-planning's `inverse_kinematics` (calculateInverseKinematics iterated to 1 mm) on a copy of the robot
    # whose only movable joints are the right arm's: the chest and head are at 0 in the rest pose
    pinned = tuple(n for n in robot.joint_names if n not in robot.arms[arm].joint_names)
    assert all(abs(q0[robot.joint_names.index(n)]) < 1e-12 or n.startswith("LARM") for n in pinned)
    ik_body = p.loadURDF(str(scene.ik_urdf), basePosition=(0, 0, -10), useFixedBase=True)
    movable = scene.pu.get_movable_joints(ik_body)
    assert [p.getJointInfo(ik_body, j)[1].decode() for j in movable] == list(robot.arms[arm].joint_names)
    hand = scene.pu.link_from_name(ik_body, f"{arm.value}_hand")
    base_offset = np.array([0.0, 0.0, -10.0])

    def success(q: np.ndarray, X: np.ndarray) -> bool:
        if np.any(q < robot.lower - 1e-9) or np.any(q > robot.upper + 1e-9):
            return False
        pe, re = ik_errors(robot, arm, q, X)
        return pe <= 1e-3 and re <= math.radians(1.0)

    def peer_solve(X: np.ndarray, rng_peer) -> np.ndarray | None:
        from scipy.spatial.transform import Rotation

        target = ((X[:3, 3] + base_offset).tolist(), Rotation.from_matrix(X[:3, :3]).as_quat().tolist())
        for attempt in range(6):          # the rest pose, then 5 random restarts
            start = q0[idx] if attempt == 0 else rng_peer.uniform(robot.lower[idx], robot.upper[idx])
            scene.pu.set_joint_positions(ik_body, movable, start)
            sol = scene.pu.inverse_kinematics(ik_body, hand, target, max_iterations=200)
            if sol is None:
                continue
            q = q0.copy()
            q[idx] = sol
            if success(q, X):
                return q
        return None

    out = {}
    rng_peer = np.random.default_rng(seed + 2)
    for name, X in sets.items():
        t_ours = t_peer = 0.0
        ok_ours = ok_peer = 0
        for k in range(0, n, batch):
            Xb = X[k:k + batch]
            for side in (("ours", "peer") if (k // batch) % 2 == 0 else ("peer", "ours")):
                if side == "ours":
                    t = time.perf_counter()
                    r = ours.solve(Xb, q_base=q0)
                    t_ours += time.perf_counter() - t
                    ok_ours += sum(success(q, x) for q, x in zip(r.q, Xb))
                else:
                    t = time.perf_counter()
                    sols = [peer_solve(x, rng_peer) for x in Xb]
                    t_peer += time.perf_counter() - t
                    ok_peer += sum(s is not None for s in sols)
        out[name] = {"ours_s": t_ours / n, "peer_s": t_peer / n, "ours_ok": ok_ours / n, "peer_ok": ok_peer / n}
    return out


def check_fk_agrees(robot, scene: PeerScene, q0, rng) -> float:
    """Largest TCP position difference (m) between pinocchio and pybullet forward kinematics."""
    from planner.robot import Arm

    worst = 0.0
    for _ in range(20):
        q = q0.copy()
        for arm in Arm:
            i = robot.arm_indices[arm]
            q[i] = rng.uniform(robot.lower[i], robot.upper[i])
        scene.set_q(q)
        for arm in Arm:
            worst = max(worst, float(np.abs(scene.tcp(arm) - robot.fk_tcp(arm, q)).max()))
    scene.set_q(q0)
    return worst


def measure(peer_dir: Path, queries: int, ik_targets: int, seed: int = 0) -> dict:
    """Everything above; raises ImportError when pybullet or the peer checkout is missing."""
    import pybullet  # noqa: F401  (fail early with a clear message)

    if (not (peer_dir / "pybullet_tools" / "utils.py").is_file()
            or not (peer_dir / "motion" / "motion_planners").is_dir()):
        raise ImportError(f"no pybullet-planning checkout (with motion/motion_planners) in {peer_dir}")
    from planner.collision import BoxObstacle, CollisionWorld, TableSpec
    from planner.gripper import GripperSpec
    from planner.parts import load_part
    from planner.robot import NEXTAGE_GO_INITIAL_DEG, RobotModel

    robot = RobotModel(ASSETS / "nextage_open.urdf", GripperSpec())
    q0 = robot.q_from_named({k: np.deg2rad(v) for k, v in NEXTAGE_GO_INITIAL_DEG.items()})
    parts = {n: load_part(ASSETS / "parts" / f"{n}.stl", scale=0.001).mesh for n in ("block", "peg")}
    X_WO = np.eye(4)
    X_WO[:3, 3] = PILLAR_XYZ
    world = CollisionWorld(robot, TableSpec(-0.15), parts, (BoxObstacle("pillar", PILLAR_SIZE, X_WO),), q_rest=q0)
    with tempfile.TemporaryDirectory() as tmp:
        urdf = peer_urdf(robot, Path(tmp) / "nextage_with_hands.urdf")
        scene = PeerScene(robot, world, q0, peer_dir, urdf)
        fk_gap = check_fk_agrees(robot, scene, q0, np.random.default_rng(seed))
        if fk_gap > 1e-6:
            raise RuntimeError(f"pybullet and pinocchio disagree on the TCP by {fk_gap:.2e} m: the scenes differ")
        scene.ik_urdf = peer_urdf(robot, Path(tmp) / "nextage_right_arm_only.urdf",
                                  tuple(n for n in robot.joint_names if not n.startswith("RARM")))
        ik = run_ik(robot, scene, q0, ik_targets, seed)
    return {"fk_gap_m": fk_gap, "motion": run_motion(robot, world, scene, q0, queries, seed), "ik": ik}


def summary_rows(r: dict) -> list[dict]:
    """Headline rows: name, ours, peer, ratio, target (for run_all)."""
    m = r["motion"]
    med = {s: float(np.median(m[s]["t"])) for s in ("ours", "peer")}
    rows = [{"name": "motion vs pybullet-planning (median time ratio)", "value": med["peer"] / med["ours"],
             "target": TARGETS["motion_ratio"], "unit": "x"}]
    for name, v in r["ik"].items():
        rows.append({"name": f"IK vs pybullet ({name}, time per target ratio)", "value": v["peer_s"] / v["ours_s"],
                     "target": TARGETS["ik_ratio"], "unit": "x"})
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--peer-dir", default=os.environ.get("PYBULLET_PLANNING_DIR", "/tmp/peers/pybullet-planning"))
    ap.add_argument("--queries", type=int, default=30)
    ap.add_argument("--ik-targets", type=int, default=1000)
    args = ap.parse_args()
    try:
        r = measure(Path(args.peer_dir), min(max(args.queries, 2), 200), min(max(args.ik_targets, 100), 5000))
    except ImportError as exc:
        what = "pybullet not installed" if exc.name == "pybullet" else f"peer not importable: {exc}"
        print(f"bench_peers: skipped: {what}. Install the peer with `pip install pybullet==3.2.7` (not a project "
              f"dependency) and check out caelan/pybullet-planning d536384 with caelan/motion-planners 5632ff7 in "
              f"its motion/ folder, then pass --peer-dir or set PYBULLET_PLANNING_DIR.")
        return 0
    print(f"load: {os.getloadavg()[0]:.2f} (1-min average) on {os.cpu_count()} cores; pybullet vs pinocchio TCP "
          f"agree to {r['fk_gap_m']:.1e} m\n")
    m = r["motion"]
    print(f"motion: {len(m['ours']['t'])} right-arm queries around the pillar, alternating per query; success = path "
          f"returned and accepted by both checkers at ≤ 0.5°/step")
    print("| planner | success | median ms | p95 ms | paths rejected by the re-check |")
    print("|---|---|---|---|---|")
    methods = m["ours"]["methods"]
    used = ", ".join(f"{methods.count(x)} {x}" for x in sorted(set(methods)))
    for side, label in (("ours", f"ours ({used})"), ("peer", "pybullet-planning BiRRT")):
        t = np.array(m[side]["t"]) * 1e3
        print(f"| {label} | {sum(m[side]['ok'])}/{len(t)} | {np.median(t):.1f} | {np.percentile(t, 95):.1f} "
              f"| {m[side]['rejected']} |")
    print(f"(ours: the right arm's roadmap of the static cell built once before the queries in "
          f"{m['roadmap_s']:.2f} s, not counted above; `cell plan` keeps it on disk)")
    print("\nIK: right arm, 1 mm / 1° and inside the limits, alternating batches of 100")
    print("| targets | ours success | ours µs/target | pybullet success | pybullet µs/target | ratio |")
    print("|---|---|---|---|---|---|")
    for name, v in r["ik"].items():
        print(f"| {name} | {v['ours_ok'] * 100:.1f} % | {v['ours_s'] * 1e6:.0f} | {v['peer_ok'] * 100:.1f} % "
              f"| {v['peer_s'] * 1e6:.0f} | {v['peer_s'] / v['ours_s']:.1f}x |")
    print()
    for row in summary_rows(r):
        print(f"{row['name']}: {row['value']:.1f}x (target ≥ {row['target']:g}x: "
              f"{'ok' if row['value'] >= row['target'] else 'MISSED'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
