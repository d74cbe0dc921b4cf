"""Hostile inputs for the robot side and the oracles that judge them (shared by tests/fuzz and benchmarks/fuzz_*).

An oracle feeds one input to the real code and returns "ok" (accepted) or "typed" (refused with the package's
own error); anything else it lets escape, and the caller counts that as a traceback. Inputs come from seeded
`random.Random` generators, so a failing case is reproduced by its seed.
"""

from __future__ import annotations

import copy
import json
import math
import random
import tempfile
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "tests" / "data"
DEMO_PLAN = DATA / "demo_plan.json"      # `cell plan cell/assets/demo_cell.yaml --out` (timed and trace trimmed)
NAMES = ("CHEST_JOINT0", "HEAD_JOINT0", "HEAD_JOINT1", *(f"RARM_JOINT{i}" for i in range(6)),
         *(f"LARM_JOINT{i}" for i in range(6)))
INIT_Q = np.array([0, 0, 0, -0.010472, 0, -1.745329, 0.26529, 0.164061, 0.055851,
                   0.010472, 0, -1.745329, -0.26529, 0.164061, -0.055851])
ODD_VALUES = [None, True, False, 0, -1, 1, 2**31, 2**70, -2**63, 1e308, -1e-308, 0.5, "", "x", "1", "yes", "nan",
              "inf", [], {}, [[]], [None], {"a": 1}, "x" * 300, "../../etc/passwd", "tcp/0.0.0.0:1", "\x00"]


def mutate_json(obj, rng: random.Random, n: int = 3):
    """A copy of a JSON-like tree with n random edits: values replaced, keys dropped or added, lists cut or grown."""
    out = copy.deepcopy(obj)
    for _ in range(n):
        out = _edit(out, rng, depth=0)
    return out


def _edit(node, rng: random.Random, depth: int):
    if isinstance(node, dict) and node and rng.random() < 0.8:
        key = rng.choice(list(node))
        r = rng.random()
        if r < 0.15:
            node.pop(key)
        elif r < 0.25:
            node[rng.choice(["extra", "version", "__class__", key + "_x"])] = rng.choice(ODD_VALUES)
        elif r < 0.55 or depth > 6:
            node[key] = _odd(rng)
        else:
            node[key] = _edit(node[key], rng, depth + 1)
        return node
    if isinstance(node, list) and node and rng.random() < 0.8:
        r = rng.random()
        if r < 0.15:
            return node[: rng.randrange(len(node))]
        if r < 0.25:
            return node + node[: rng.randrange(1, 4)]
        i = rng.randrange(len(node))
        node[i] = _odd(rng) if r < 0.5 or depth > 6 else _edit(node[i], rng, depth + 1)
        return node
    return _odd(rng)


def _odd(rng: random.Random):
    r = rng.random()
    if r < 0.6:
        return copy.deepcopy(rng.choice(ODD_VALUES))
    if r < 0.8:
        return rng.choice([math.nan, math.inf, -math.inf, rng.uniform(-1e6, 1e6), rng.randint(-10**6, 10**6)])
    return [rng.uniform(-10, 10) for _ in range(rng.randrange(0, 50))]


def damage_bytes(data: bytes, rng: random.Random) -> bytes:
    """data with random bytes flipped, a piece cut out or junk spliced in (or truncated)."""
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        r = rng.random()
        if not b:
            break
        i = rng.randrange(len(b))
        if r < 0.5:
            for k in range(i, min(len(b), i + rng.randint(1, 16))):
                b[k] = rng.randrange(256)
        elif r < 0.7:
            del b[i:i + rng.randint(1, 4096)]
        elif r < 0.85:
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
        else:
            del b[i:]
    return bytes(b)


# ---- inputs ---------------------------------------------------------------------------------------------------
def trajectory_doc(rng: random.Random) -> dict:
    """A valid Trajectory message from INIT_Q (min-jerk on a few joints), before mutation."""
    n = rng.randint(2, 80)
    T = max(0.05, n / 200.0)
    t = np.linspace(0.0, T, n)
    s = t / T
    joints = rng.sample(range(15), rng.randint(1, 4))
    d = np.array([rng.uniform(-0.05, 0.05) for _ in joints])
    pos = 10 * s**3 - 15 * s**4 + 6 * s**5
    vel = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
    acc = (60 * s - 180 * s**2 + 120 * s**3) / T**2
    q = INIT_Q[joints] + pos[:, None] * d
    return {"version": 1, "id": f"fuzz-{rng.randrange(10**6)}", "joint_names": [NAMES[j] for j in joints],
            "times": t.tolist(), "positions": q.tolist(), "velocities": (vel[:, None] * d).tolist(),
            "accelerations": (acc[:, None] * d).tolist()}


def trajectory_payload(rng: random.Random) -> bytes:
    """A trajectory message, mutated, or damaged bytes, or a pathological shape."""
    r = rng.random()
    doc = trajectory_doc(rng)
    if r < 0.55:
        return json.dumps(mutate_json(doc, rng, rng.randint(1, 5))).encode()
    if r < 0.75:
        return damage_bytes(json.dumps(doc).encode(), rng)
    if r < 0.85:
        k = rng.choice([2000, 20000])
        return json.dumps({**doc, "joint_names": [f"J{i}" for i in range(k)]}).encode()
    if r < 0.92:
        return json.dumps({**doc, "times": ["x"] * rng.choice([1000, 100000])}).encode()
    return bytes(rng.randrange(256) for _ in range(rng.randint(0, 200)))


SMALL_DOCS = {
    "StopMsg": {"version": 1, "reason": "fuzz"},
    "GripperMsg": {"version": 1, "arm": "left", "command": "open", "opening_m": 0.03, "while_moving": False},
    "FaultMsg": {"version": 1, "drop_state": False},
}


def small_payload(rng: random.Random, doc: dict) -> bytes:
    return (json.dumps(mutate_json(doc, rng, rng.randint(1, 3))).encode() if rng.random() < 0.7
            else damage_bytes(json.dumps(doc).encode(), rng))


CONTROL_DOCS = {
    "TeachRequest": {"version": 1, "source": "synthetic", "max_frames": 5},
    "PlanRequest": {"version": 1, "scene": None, "time_limit_s": 5},
    "RunRequest": {"version": 1, "scene": None, "plan": None, "dry_run": True, "time_limit_s": 5},
    "StopRequest": {"version": 1, "reason": "fuzz"},
}


# ---- oracles --------------------------------------------------------------------------------------------------
class Oracles:
    """The real code under each input kind; built once (limits, the demo cell's document, the plan)."""

    def __init__(self, workdir: Path) -> None:
        from cell.demo import write_demo_cell
        from drivers.limits import CONTROLLER_ORDER, RobotLimits

        self.workdir = workdir
        self.limits = RobotLimits.from_urdf(REPO / "cell" / "assets" / "nextage_open.urdf",
                                            joint_names=CONTROLLER_ORDER)
        self.cell_path = write_demo_cell(workdir, 7447)
        self.cell_doc = yaml.safe_load(self.cell_path.read_text())
        self.plan_doc = json.loads(DEMO_PLAN.read_text())
        self._cell = None

    def trajectory(self, payload: bytes) -> str:
        from drivers.admission import check
        from drivers.validation import Tolerances

        _, violations, _ = check(payload, self.limits, INIT_Q, np.zeros(15), Tolerances())
        return "typed" if violations else "ok"

    def small(self, name: str, payload: bytes) -> str:
        from drivers import messages as m
        from drivers.errors import DriverError
        try:
            m.decode(getattr(m, name), payload)
        except DriverError:
            return "typed"
        return "ok"

    def control(self, name: str, payload: bytes) -> str:
        from cell import control as c
        from cell.errors import CellError
        try:
            c.decode(getattr(c, name), payload)
        except CellError:
            return "typed"
        return "ok"

    def cell_file(self, doc) -> str:
        from cell.config import load_cell
        from cell.errors import CellError
        path = self.workdir / "fuzz_cell.yaml"
        path.write_text(yaml.safe_dump(doc) if not isinstance(doc, bytes) else "")
        if isinstance(doc, bytes):
            path.write_bytes(doc)
        try:
            load_cell(path)
        except CellError:
            return "typed"
        return "ok"

    def plan_file(self, text: str | bytes) -> str:
        from cell.build import Cell
        from cell.errors import CellError
        from cell.plan_meaning import check_plan_meaning
        from planner.errors import PlannerError
        from planner.plan import PlanResult
        if self._cell is None:
            self._cell = Cell.load(self.cell_path)
        path = self.workdir / "fuzz_plan.json"
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        try:
            plan = PlanResult.load(path)
            c = self._cell
            check_plan_meaning(plan, c.robot, c.config.part_names, c.config.assembly.relative_pose.matrix(),
                               c.config.assembly.position_xy_m)
        except (PlannerError, CellError):
            return "typed"
        return "ok"

    def mcap(self, data: bytes, limit_frames: int = 3) -> str:
        from perception.errors import PerceptionError
        from perception.sources import McapSource
        path = self.workdir / "fuzz.mcap"
        path.write_bytes(data)
        src = McapSource(path, "/camera/image_raw/compressed", "/camera/camera_info")
        try:
            src.open()
            for k, _ in enumerate(src.frames()):
                if k + 1 >= limit_frames:
                    break
        except PerceptionError:
            return "typed"
        finally:
            src.close()
        return "ok"


def mcap_seed_bytes() -> bytes:
    """A small real recording to damage (a scene recording, ~0.5 MB)."""
    return (DATA / "scene_upright.mcap").read_bytes()


def damaged_mcap(data: bytes, rng: random.Random) -> bytes:
    """A recording damaged anywhere, or in its first 4 KiB (header, schema text, first chunk's start)."""
    if rng.random() < 0.5:
        return damage_bytes(data[:4096], rng) + data[4096:]
    return damage_bytes(data, rng)


def new_workdir() -> Path:
    return Path(tempfile.mkdtemp(prefix="fuzz-"))
