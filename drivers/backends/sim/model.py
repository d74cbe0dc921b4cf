"""Generate the MuJoCo model of the cell from a `SimWorld`: robot (URDF), table, free parts, two-finger grippers.

Contact groups (MuJoCo contype/conaffinity bits): parts touch everything; fingers and palms touch parts and the
table; the arm links touch parts only (the planner keeps them clear of the table and of each other, and their
boxes are coarse). A part touches the table through its convex hull, which is exact against a plane, and
everything else through its convex pieces (a part with a bore on the table makes 4 contacts, not 4 per piece).

Robot joints are position-servoed (PD on the commanded q and qd, gravity compensated); the
URDF's effort limit bounds each joint's total actuator torque and its velocity limit bounds the commanded qd
(MuJoCo's URDF import drops velocity limits). Fingers are force-limited position servos along the closing axis y_G.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from drivers.backends.sim.decompose import convex_pieces
from drivers.backends.sim.world import SimWorld
from drivers.errors import DriverError

PART, TABLE, HAND, ARM, HULL = 1, 2, 4, 8, 16
ARMATURE = 0.05              # kg m^2 reflected rotor inertia per joint (stabilises the stiff servo)
FINGER_MASS_KG = 0.05
FINGER_KP = 5000.0           # N/m: closing aims 1 cm past shut, > 40 N however thin the part (the force limit
FINGER_KV = 200.0            # N s/m    then sets the squeeze)
PAD_SOLREF = [0.004, 1.0]    # stiff pad contact (time constant 2 x the 2 ms step): a grasp barely yields
# MuJoCo's contact stiffness scales with the contact's effective mass: with its default impedance (0.95) a 40 N
# squeeze pushes the pads 5 mm into a 4 g pin. Impedance near 1 keeps a pad within ~0.2 mm of any part's surface.
PAD_SOLIMP = [0.99, 0.999, 0.001, 0.5, 2.0]
NOSLIP_ITERATIONS = 0        # post-solve that removes the soft contacts' slow creep in a static grasp
PAD_TORSION = 0.01           # torsional friction (m) of a pad patch: holds a part against turning in the grasp


@dataclass
class SimModel:
    """The compiled model and where things are in it."""

    model: mujoco.MjModel
    joint_names: tuple[str, ...]
    qpos_adr: np.ndarray         # per robot joint
    dof_adr: np.ndarray
    act_pos: np.ndarray          # position actuator per robot joint
    act_vel: np.ndarray          # velocity actuator per robot joint
    finger_joints: dict[str, list[int]]          # arm -> qpos address of each finger's slide
    finger_dofs: dict[str, list[int]]
    finger_acts: dict[str, list[int]]
    part_bodies: dict[str, int]
    part_qpos: dict[str, int]
    part_dof: dict[str, int]
    hand_bodies: dict[str, set[int]]


def _quat(R: np.ndarray) -> list[float]:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return [w, x, y, z]


def urdf_limits(urdf: Path) -> dict[str, tuple[float, float]]:
    """Each URDF joint's (effort N m or N, velocity rad/s or m/s) from its <limit>; 0 where not given."""
    try:
        root = ET.parse(urdf).getroot()
    except (OSError, ET.ParseError) as exc:
        raise DriverError(f"sim: cannot read the joint limits of {urdf}: {exc}") from None
    out = {}
    for j in root.iter("joint"):
        lim = j.find("limit")
        if lim is not None:
            try:
                out[j.get("name")] = (float(lim.get("effort", 0)), float(lim.get("velocity", 0)))
            except ValueError:
                raise DriverError(f"sim: {urdf}: joint {j.get('name')!r} has a non-numeric effort or velocity "
                                  f"limit") from None
    return out


def build_model(world: SimWorld, joint_names: tuple[str, ...]) -> SimModel:
    """Compile the cell's MuJoCo model; `joint_names` (controller order) must all be URDF joints."""
    try:
        spec = mujoco.MjSpec.from_file(str(world.urdf))
    except Exception as exc:  # mujoco raises ValueError with its parser message
        raise DriverError(f"sim: MuJoCo cannot read the URDF {world.urdf}: {exc}") from exc
    spec.option.timestep = world.timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    spec.option.noslip_iterations = NOSLIP_ITERATIONS
    spec.compiler.fusestatic = False         # keep the hand bodies: contacts are reported per hand
    mu = world.friction
    for g in spec.geoms:
        g.contype, g.conaffinity = ARM, PART
    known = {j.name: j for j in spec.joints}
    unknown = [n for n in joint_names if n not in known]
    if unknown:
        raise DriverError(f"sim: joints {unknown} are not in {world.urdf}; it has {sorted(known)}")
    for b in spec.bodies:
        if b.name != "world":
            b.gravcomp = 1.0
    limits = urdf_limits(world.urdf)
    for name in joint_names:
        j = known[name]
        j.armature = ARMATURE
        effort, velocity = limits.get(name, (0.0, 0.0))
        if effort > 0:       # the PD pair's summed torque saturates at the URDF's effort
            j.actfrclimited, j.actfrcrange = mujoco.mjtLimited.mjLIMITED_TRUE, [-effort, effort]
        else:
            j.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
        a = spec.add_actuator(name=f"{name}_pos", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=world.joint_kp)
        b = spec.add_actuator(name=f"{name}_vel", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        b.set_to_velocity(kv=world.joint_kv)
        if velocity > 0:     # the commanded joint speed is clipped to the URDF's velocity limit
            b.ctrllimited, b.ctrlrange = mujoco.mjtLimited.mjLIMITED_TRUE, [-velocity, velocity]
    _add_table(spec, world, mu)
    for arm, link in world.hands.items():
        _add_hand(spec, world, arm, link, mu)
    for part in world.parts:
        _add_part(spec, part, mu)
    try:
        model = spec.compile()
    except Exception as exc:
        raise DriverError(f"sim: the generated MuJoCo model does not compile: {exc}") from exc
    jid = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in joint_names]
    act = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n)  # noqa: E731
    fj = {arm: [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{arm}_finger_{i}") for i in (0, 1)]
          for arm in world.hands}
    bodies = {p.name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, p.name) for p in world.parts}
    hand_bodies = {}
    for arm in world.hands:
        root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{arm}_hand")
        hand_bodies[arm] = {root, *(int(model.jnt_bodyid[j]) for j in fj[arm])}
    return SimModel(
        model=model, joint_names=tuple(joint_names),
        qpos_adr=np.array([model.jnt_qposadr[j] for j in jid]), dof_adr=np.array([model.jnt_dofadr[j] for j in jid]),
        act_pos=np.array([act(f"{n}_pos") for n in joint_names]),
        act_vel=np.array([act(f"{n}_vel") for n in joint_names]),
        finger_joints={a: [int(model.jnt_qposadr[j]) for j in js] for a, js in fj.items()},
        finger_dofs={a: [int(model.jnt_dofadr[j]) for j in js] for a, js in fj.items()},
        finger_acts={a: [act(f"{a}_finger_{i}") for i in (0, 1)] for a in world.hands},
        part_bodies=bodies,
        part_qpos={n: int(model.jnt_qposadr[model.body_jntadr[b]]) for n, b in bodies.items()},
        part_dof={n: int(model.jnt_dofadr[model.body_jntadr[b]]) for n, b in bodies.items()},
        hand_bodies=hand_bodies)


def _add_table(spec: mujoco.MjSpec, world: SimWorld, mu: float) -> None:
    t = world.table
    cx, cy = np.mean(t.x_range_m), np.mean(t.y_range_m)
    hx, hy = (t.x_range_m[1] - t.x_range_m[0]) / 2, (t.y_range_m[1] - t.y_range_m[0]) / 2
    g = spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[hx, hy, t.thickness_m / 2],
                                pos=[cx, cy, t.height_m - t.thickness_m / 2])
    g.contype, g.conaffinity, g.friction = TABLE, HULL | HAND, [mu, 0.005, 0.0001]


def _add_hand(spec: mujoco.MjSpec, world: SimWorld, arm: str, link: str, mu: float) -> None:
    gr = world.gripper
    parent = spec.body(link)
    if parent is None:
        raise DriverError(f"sim: hands.{arm} = {link!r} is not a link of {world.urdf}")
    X = np.asarray(gr.X_LG)
    hand = parent.add_body(name=f"{arm}_hand", pos=X[:3, 3], quat=_quat(X[:3, :3]))
    hand.gravcomp = 1.0
    palm_z = -gr.tcp_depth_m - gr.palm_depth_m / 2
    g = hand.add_geom(name=f"{arm}_palm", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, palm_z],
                      size=[gr.palm_height_m / 2, gr.palm_width_m / 2, gr.palm_depth_m / 2], mass=0.5)
    g.contype, g.conaffinity = HAND, PART | TABLE
    finger_z = -gr.tcp_depth_m + gr.finger_length_m / 2
    for i, sign in enumerate((-1.0, 1.0)):
        # slide coordinate s = half the jaw opening: the pad face is at y = sign * s
        f = hand.add_body(name=f"{arm}_finger_{i}_body", pos=[0, 0, 0])
        f.gravcomp = 1.0
        j = f.add_joint(name=f"{arm}_finger_{i}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, sign, 0],
                        range=[0.0, gr.max_opening_m / 2], damping=0.0, armature=0.01)
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        g = f.add_geom(name=f"{arm}_finger_{i}_geom", type=mujoco.mjtGeom.mjGEOM_BOX,
                       pos=[0, sign * gr.finger_thickness_m / 2, finger_z],
                       size=[gr.finger_width_m / 2, gr.finger_thickness_m / 2, gr.finger_length_m / 2],
                       mass=FINGER_MASS_KG)
        g.contype, g.conaffinity, g.condim = HAND, PART | TABLE, 4
        g.friction = [mu, PAD_TORSION, 0.0001]
        g.solref, g.solimp = PAD_SOLREF, PAD_SOLIMP
        g.priority = 1           # a pad-part contact takes the pad's parameters, not their mean with the part's
        a = spec.add_actuator(name=f"{arm}_finger_{i}", target=f"{arm}_finger_{i}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=FINGER_KP, kv=FINGER_KV)
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-gr.grip_force_n, gr.grip_force_n]
    # the jaws are geared together (a parallel gripper): a grasp centres the part between the pads
    eq = spec.add_equality(name=f"{arm}_jaws", type=mujoco.mjtEq.mjEQ_JOINT)
    eq.name1, eq.name2 = f"{arm}_finger_0", f"{arm}_finger_1"
    eq.objtype = mujoco.mjtObj.mjOBJ_JOINT
    eq.data[:5] = [0.0, 1.0, 0.0, 0.0, 0.0]


def _add_part(spec: mujoco.MjSpec, part, mu: float) -> None:
    mesh = trimesh.load(part.mesh, force="mesh")
    mesh.apply_scale(part.scale)
    X = np.asarray(part.X_WP)
    body = spec.worldbody.add_body(name=part.name, pos=X[:3, 3], quat=_quat(X[:3, :3]))
    body.add_freejoint(name=f"{part.name}_free")
    body.explicitinertial = True
    body.mass = part.mass_kg
    body.ipos = list(part.com_m)
    inertia = np.asarray(part.inertia_kg_m2)
    body.fullinertia = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]
    pieces = convex_pieces(mesh)
    if len(pieces) == 1:         # convex: the one piece is the hull too
        groups = [(f"{part.name}_hull0", pieces[0], PART | HULL, PART | HAND | ARM | TABLE)]
    else:
        hull = mesh.convex_hull
        groups = [(f"{part.name}_hull{k}", vf, PART, PART | HAND | ARM) for k, vf in enumerate(pieces)]
        groups.append((f"{part.name}_table_hull", (hull.vertices, hull.faces), HULL, TABLE))
    for name, (v, f), contype, conaffinity in groups:
        spec.add_mesh(name=name, uservert=np.asarray(v, float).ravel().tolist(),
                      userface=np.asarray(f, int).ravel().tolist())
        g = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, mass=0.0)
        g.contype, g.conaffinity, g.condim = contype, conaffinity, 4
        g.friction = [mu, PAD_TORSION, 0.0001]
