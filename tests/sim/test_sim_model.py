"""The generated MuJoCo cell: world-file validation, geometry against the planner's kinematics, the pocket kept
open by the convex decomposition, parts resting on the table, and a grasp that holds in physics."""

from __future__ import annotations

import json
import time

import mujoco
import numpy as np
import pytest
import trimesh

from cell.build import Cell
from cell.robot_link import rest_in_controller_order
from cell.sim_cell import sim_world
from drivers.backends.sim.backend import SimBackend
from drivers.backends.sim.decompose import box_pieces, convex_pieces
from drivers.backends.sim.model import build_model
from drivers.backends.sim.world import SimWorld
from drivers.errors import DriverError
from drivers.limits import CONTROLLER_ORDER, RobotLimits
from planner.robot import Arm
from tests.conftest import ASSETS


@pytest.fixture(scope="module")
def cell() -> Cell:
    return Cell.load(ASSETS / "demo_cell.yaml")


@pytest.fixture(scope="module")
def world(cell) -> SimWorld:
    return sim_world(cell)


def _pose(model, data, body: str) -> np.ndarray:
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = data.xmat[b].reshape(3, 3), data.xpos[b]
    return X


def test_world_file_errors_name_the_key(tmp_path, world):
    good = json.loads(world.model_dump_json())
    bad = dict(good, friction=-1)
    (tmp_path / "w.json").write_text(json.dumps(bad))
    with pytest.raises(DriverError, match=r"w.json: friction: .*greater than 0"):
        SimWorld.from_file(tmp_path / "w.json")
    bad = dict(good, hands={"middle": "RARM_JOINT5_Link"})
    (tmp_path / "w.json").write_text(json.dumps(bad))
    with pytest.raises(DriverError, match=r"hands: .*middle.*valid: left, right"):
        SimWorld.from_file(tmp_path / "w.json")
    bad = dict(good, parts=[dict(good["parts"][0], mesh=str(tmp_path / "nope.stl"))])
    (tmp_path / "w.json").write_text(json.dumps(bad))
    with pytest.raises(DriverError, match="missing files.*nope.stl"):
        SimWorld.from_file(tmp_path / "w.json")
    with pytest.raises(DriverError, match="does not exist"):
        SimWorld.from_file(tmp_path / "absent.json")


def test_unknown_hand_link_is_refused(world):
    w = world.model_copy(update={"hands": {"right": "NO_SUCH_LINK"}})
    with pytest.raises(DriverError, match="hands.right = 'NO_SUCH_LINK' is not a link"):
        build_model(w, CONTROLLER_ORDER)


def test_tcp_and_parts_where_the_planner_has_them(cell, world):
    """The generated hands sit at the planner's TCP (pinocchio FK) and the parts at their initial poses."""
    sm = build_model(world, CONTROLLER_ORDER)
    d = mujoco.MjData(sm.model)
    d.qpos[sm.qpos_adr] = rest_in_controller_order(cell)
    mujoco.mj_forward(sm.model, d)
    for arm in ("left", "right"):
        X_mj = _pose(sm.model, d, f"{arm}_hand")
        X_pin = cell.robot.fk_tcp(Arm(arm), cell.q_rest)
        assert np.allclose(X_mj, X_pin, atol=1e-6), arm
    for name, X in cell.initial_poses().items():
        assert np.allclose(_pose(sm.model, d, name), X, atol=1e-9)
    # one actuator pair per controller joint, one per finger
    assert sm.model.nu == 2 * len(CONTROLLER_ORDER) + 4


def _round_hole_block() -> trimesh.Trimesh:
    """A 70 x 70 x 40 mm block with a 26 mm bore 30 mm deep (m): concave and not a union of boxes."""
    block = trimesh.creation.box(extents=(0.07, 0.07, 0.04))
    block.apply_translation((0, 0, 0.02))
    bore = trimesh.creation.cylinder(radius=0.013, height=0.031, sections=32)
    bore.apply_translation((0, 0, 0.0255))
    return trimesh.boolean.difference([block, bore], engine="manifold")


def _pocket_open_and_solid_covered(mesh, pieces, pocket) -> None:
    hulls = [trimesh.Trimesh(v, f).convex_hull for v, f in pieces]
    assert len(pieces) > 1
    assert not any(h.contains(pocket).any() for h in hulls)
    solid = trimesh.sample.volume_mesh(mesh, 2000)
    covered = np.zeros(len(solid), bool)
    for h in hulls:
        covered |= h.contains(solid)
    assert covered.mean() > 0.99


def test_demo_block_is_cut_into_exact_boxes(cell, tmp_path):
    """The demo block (faces all axis-aligned) becomes disjoint boxes with exactly its volume; no CoACD."""
    mesh = cell.parts["block"].mesh
    pieces = convex_pieces(mesh, cache=tmp_path)
    assert all(len(v) == 8 for v, _ in pieces)
    # hand-computed from scripts/make_demo_parts.py: 90 x 70 x 50 mm less the 28 x 28 x 30 mm pocket
    volumes = [trimesh.Trimesh(v, f).volume for v, f in pieces]
    assert sum(volumes) == pytest.approx((90 * 70 * 50 - 28 * 28 * 30) * 1e-9, rel=1e-9)
    # the pocket (28 x 28 mm, 30 mm deep from the 50 mm top), less 0.5 mm at its walls
    g = np.linspace(-0.0135, 0.0135, 8)
    pocket = np.array([[x, y, z] for x in g for y in g for z in np.linspace(0.0205, 0.0495, 6)])
    _pocket_open_and_solid_covered(mesh, pieces, pocket)
    pts = trimesh.sample.volume_mesh(mesh, 2000)
    inside = sum(trimesh.Trimesh(v, f).contains(pts).astype(int) for v, f in pieces)
    assert inside.max() == 1                 # disjoint: no point of the solid is in two boxes
    assert not list(tmp_path.glob("coacd-*.npz"))


def test_tilted_faces_are_not_boxes():
    """A part with a face off the axes is not a union of axis-aligned boxes."""
    wedge = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    wedge = trimesh.Trimesh(wedge.vertices * [1, 1, 1] + np.outer(wedge.vertices[:, 0] > 0, [0, 0, 0.01]),
                            wedge.faces)
    assert box_pieces(wedge) is None
    assert box_pieces(_round_hole_block()) is None


@pytest.mark.slow
def test_coacd_keeps_a_round_bore_open_and_is_cached(tmp_path):
    """CoACD pieces of a bored block turned off the axes (no exact boxes or prisms): nothing fills the bore;
    together they hold the solid; cached by content."""
    tilt = trimesh.transformations.rotation_matrix(np.radians(20), [1, 0, 0])
    mesh = _round_hole_block()
    mesh.apply_transform(tilt)
    pieces = convex_pieces(mesh, cache=tmp_path)
    # the bore (r 13 mm from z 10 mm up), less 1 mm at its wall
    r, a = np.meshgrid(np.linspace(0, 0.012, 5), np.linspace(0, 2 * np.pi, 12, endpoint=False))
    bore = np.array([[ri * np.cos(ai), ri * np.sin(ai), z] for ri, ai in zip(r.ravel(), a.ravel())
                     for z in np.linspace(0.0115, 0.0395, 5)]) @ tilt[:3, :3].T
    _pocket_open_and_solid_covered(mesh, pieces, bore)
    again = convex_pieces(mesh, cache=tmp_path)
    assert all(np.array_equal(x[0], y[0]) for x, y in zip(pieces, again))
    assert list(tmp_path.glob("coacd-*.npz"))


def test_peg_drops_into_the_pocket_and_stays(cell, world):
    """In physics the peg, let go 5 mm above the pocket and 1 mm off its axis, falls in and rests on its cap at
    the CAD X_AB (the pocket is a pocket, not a filled hull)."""
    X_AB = cell.relative_pose()
    by_name = {p.name: p for p in world.parts}
    X_WA = np.asarray(by_name["block"].X_WP)
    X_WB = X_WA @ X_AB
    X_WB[:3, 3] += X_WA[:3, :3] @ [0.001, 0.0, 0.005]
    parts = (by_name["block"], by_name["peg"].model_copy(update={"X_WP": X_WB.tolist()}))
    sm = build_model(world.model_copy(update={"parts": parts}), CONTROLLER_ORDER)
    m, d = sm.model, mujoco.MjData(sm.model)
    d.qpos[sm.qpos_adr] = rest_in_controller_order(Cell.load(ASSETS / "demo_cell.yaml"))
    d.ctrl[sm.act_pos] = d.qpos[sm.qpos_adr]
    mujoco.mj_forward(m, d)
    for _ in range(int(1.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    rel = np.linalg.inv(_pose(m, d, "block")) @ _pose(m, d, "peg")
    # the stem's 2 mm clearance lets it settle anywhere within 2 mm of the axis; the cap rests on the block top
    assert abs(rel[2, 3] - X_AB[2, 3]) < 5e-4
    assert np.linalg.norm(rel[:2, 3] - X_AB[:2, 3]) < 2.5e-3
    assert np.degrees(np.arccos(np.clip(rel[2, 2], -1, 1))) < 1.0
    assert np.linalg.norm(d.qvel[sm.part_dof["peg"]:sm.part_dof["peg"] + 3]) < 1e-3     # at rest


def test_convex_part_is_one_piece():
    box = trimesh.creation.box((0.05, 0.04, 0.03))
    assert len(convex_pieces(box)) == 1


@pytest.fixture
def backend(cell, world):
    limits = RobotLimits.from_urdf(cell.config.robot.urdf, joint_names=CONTROLLER_ORDER)
    b = SimBackend(limits, world, initial_q=rest_in_controller_order(cell), time_factor=0.0)
    b.open()
    yield b
    b.close()


def test_parts_rest_on_the_table_and_robot_holds_its_pose(cell, backend):
    assert backend.sim_time_s >= 0.5          # settled at open
    for name, X in backend.part_poses().items():
        X0 = cell.initial_poses()[name]
        assert np.linalg.norm(X[:3, 3] - X0[:3, 3]) < 1e-3, name
    st = backend.state()
    assert np.abs(st.q - rest_in_controller_order(cell)).max() < 2e-3       # gravity compensated servo


def test_sim_faults_are_checked(backend):
    from drivers.messages import FaultMsg, NudgeSpec

    with pytest.raises(DriverError, match="nudge part 'bolt' is unknown; valid: \\['block', 'peg'\\]"):
        backend.set_faults(FaultMsg(nudge=NudgeSpec(part="bolt", xyz_m=(0.02, 0, 0))))
    with pytest.raises(DriverError, match="exist only on the mock"):
        backend.set_faults(FaultMsg(die_at_fraction=0.5))
    assert backend.set_faults(FaultMsg(friction=0.2)) == {"friction": 0.2}


def test_gripper_width_is_checked(backend):
    with pytest.raises(DriverError, match=r"opening_m 0.2 is outside \(0, 0.085\] m"):
        backend.gripper("left", "open", 1.0, opening_m=0.2)
    with pytest.raises(DriverError, match="valid arms"):
        backend.gripper("middle", "open", 1.0)


def test_physical_fault_switches_on_the_command_line():
    from drivers.bridge import parse_fault

    n = parse_fault("nudge=peg@0.02,-0.01@2").nudge
    assert (n.part, n.xyz_m, n.at_trajectory) == ("peg", (0.02, -0.01, 0.0), 2)
    assert parse_fault("friction=0.1").friction == 0.1 and parse_fault("topple=block").topple == "block"
    with pytest.raises(DriverError, match="--fault 'nudge=peg@0.02'"):
        parse_fault("nudge=peg@0.02")
    with pytest.raises(DriverError, match="valid: .*friction=MU, nudge=PART@DX,DY\\[@K\\], topple=PART"):
        parse_fault("slip")


def test_mock_refuses_physical_faults_and_nudges_only_with_parts():
    from drivers.backends.mock import MockBackend
    from drivers.messages import FaultMsg, NudgeSpec

    limits = RobotLimits.from_urdf(ASSETS / "nextage_open.urdf", joint_names=CONTROLLER_ORDER)
    mock = MockBackend(limits)
    with pytest.raises(DriverError, match=r"\['friction'\] need parts and physics: use --backend sim"):
        mock.set_faults(FaultMsg(friction=0.1))
    with pytest.raises(DriverError, match="nudge .*only with --sim-world"):
        mock.set_faults(FaultMsg(nudge=NudgeSpec(part="peg", xyz_m=(0.02, 0, 0))))


def test_kinematic_parts_follow_the_hand_that_closed_on_them(cell, world):
    """The mock's parts: a hand closed around a part carries it rigidly; opening leaves it in place."""
    from drivers.backends.kinematic_parts import KinematicParts

    kp = KinematicParts(world, CONTROLLER_ORDER)
    q = rest_in_controller_order(cell)
    assert np.allclose(kp.tcp("right", q), cell.robot.fk_tcp(Arm.RIGHT, cell.q_rest), atol=1e-9)
    assert kp.grip("right", q) is None                       # nothing between the jaws at rest
    # put the block around the right TCP, close, move the arm: the block keeps its pose in the hand
    X_WG = kp.tcp("right", q)
    kp.poses["block"] = X_WG.copy()
    kp.poses["block"][:3, 3] = X_WG[:3, 3] - X_WG[:3, :3] @ np.array([0.0, 0.0, 0.01])
    X_GP = np.linalg.inv(X_WG) @ kp.poses["block"]
    assert kp.grip("right", q) == "block"
    q2 = q.copy()
    q2[CONTROLLER_ORDER.index("RARM_JOINT0")] += 0.3
    kp.follow(q2)
    assert np.allclose(kp.poses["block"], kp.tcp("right", q2) @ X_GP, atol=1e-12)
    kp.release("right")
    kp.follow(q)
    assert np.allclose(kp.poses["block"], kp.tcp("right", q2) @ X_GP, atol=1e-12)   # stays where let go


def _pick_block(cell, world, plan, timed):
    """Transit, approach, close and lift the block on a fresh sim; the block's pose and the joint state after."""
    from cell.closed_loop import chunks
    from cell.execute import plan_steps, to_driver_trajectory
    from drivers.motion import expand

    limits = RobotLimits.from_urdf(cell.config.robot.urdf, joint_names=CONTROLLER_ORDER)
    b = SimBackend(limits, world, initial_q=rest_in_controller_order(cell), time_factor=0.0)
    b.open()
    try:
        steps = plan_steps(timed)
        end = next(c.end for c in chunks(plan, timed) if c.before == "lift")
        k = 0
        for kind, obj in steps[:end]:
            if kind == "trajectory":
                seg = plan.segments[k]
                if seg.gripper_after == "close":
                    b.gripper(seg.arm.value, "open", 10.0, opening_m=seg.opening_m)
                b.start(expand(to_driver_trajectory(obj), limits.names, b.state().q))
                deadline = time.monotonic() + 60
                while b.take_end() is None and time.monotonic() < deadline:
                    time.sleep(0.002)
                k += 1
            else:
                b.gripper(obj.arm, obj.command.value, 10.0)
        time.sleep(0.05)
        return b.part_poses()["block"], b.state().q, plan.segments[k - 1]
    finally:
        b.close()


@pytest.mark.slow
def test_grasp_holds_in_physics_and_runs_are_repeatable(cell, world):
    """The demo's first pick in physics: the block rises with the hand where the grasp puts it, and a second
    run of the same commands gives the same poses (the physics pauses at rest, so wall timing does not matter)."""
    from cell.planning import plan_cell, time_and_check

    plan = plan_cell(cell)
    timed, _ = time_and_check(cell, plan)
    X1, q1, lift = _pick_block(cell, world, plan, timed)
    X2, q2, _ = _pick_block(cell, world, plan, timed)
    q_plan = cell.robot.q_from_named(dict(zip(CONTROLLER_ORDER, q1)), base=cell.q_rest)
    X_expected = cell.robot.fk_tcp(lift.arm, q_plan) @ lift.X_GP
    assert X1[2, 3] > cell.initial_poses()["block"][2, 3] + 0.05          # lifted off the table
    assert np.linalg.norm(X1[:3, 3] - X_expected[:3, 3]) < 0.003            # in the hand where the grasp puts it
    assert np.allclose(X1, X2, atol=1e-6) and np.allclose(q1, q2, atol=1e-6)


def test_urdf_effort_and_velocity_limits_drive_the_joint_servos(world):
    """The URDF's <limit effort velocity> (read here from the file's text) bound each servo's torque and speed."""
    import xml.etree.ElementTree as ET

    sm = build_model(world, CONTROLLER_ORDER)
    m = sm.model
    urdf = {j.get("name"): j.find("limit") for j in ET.parse(world.urdf).getroot().iter("joint")}
    for k, name in enumerate(CONTROLLER_ORDER):
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        effort, velocity = float(urdf[name].get("effort")), float(urdf[name].get("velocity"))
        assert m.jnt_actfrclimited[jid] and np.allclose(m.jnt_actfrcrange[jid], [-effort, effort]), name
        assert m.actuator_ctrllimited[sm.act_vel[k]] and np.allclose(m.actuator_ctrlrange[sm.act_vel[k]],
                                                                     [-velocity, velocity]), name
    assert float(urdf["RARM_JOINT0"].get("effort")) == 150.0      # hand-read from the URDF: the test sees a value
    # a 1 rad step asks the 2000 N m/rad servo for 2000 N m: the joint gets no more than the URDF's effort
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    k = CONTROLLER_ORDER.index("RARM_JOINT0")
    d.ctrl[sm.act_pos[k]] = d.qpos[sm.qpos_adr[k]] + 1.0
    mujoco.mj_step(m, d)
    assert abs(d.qfrc_actuator[sm.dof_adr[k]]) == pytest.approx(150.0, rel=1e-6)


@pytest.mark.slow
def test_teach_on_images_of_the_pair_the_physics_assembled(cell, world, tmp_path):
    """The sim teaches on rendered images of the pair as the physics settles it; perception's X_AB agrees with the
    physics' (the settled pose is its own truth: the peg rests on its cap, within the stem's 2 mm clearance)."""
    from perception.parts import pose_error
    from cell.demo import write_demo_cell
    from cell.sim_cell import settled_X_AB, sim_teach_source
    from cell.vision import teach

    X_AB = cell.relative_pose()
    settled = settled_X_AB(cell, world, X_AB)
    assert abs(settled[2, 3] - X_AB[2, 3]) < 5e-4 and np.linalg.norm(settled[:2, 3] - X_AB[:2, 3]) < 2.5e-3
    tcell = Cell.load(write_demo_cell(tmp_path))
    taught = teach(tcell, sim_teach_source(tcell, settled), source_name="sim")
    dt, dr = pose_error(settled, taught.X_AB)
    assert dt < 1e-3 and dr < 0.5, (dt, dr)
    assert taught.path.is_file() and taught.info["source"] == "sim"
