"""Joint limits the bridge enforces: names, position/velocity/acceleration/jerk per joint, from URDF or a
JSON/YAML file."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from drivers.errors import DriverError

PLANNING_ACCELERATION = 1.5          # rad/s^2: MoveIt's Nextage arm cap, what the planner should aim for
HARD_ACCELERATION = 2.0 * PLANNING_ACCELERATION   # rad/s^2: what the bridge accepts (URDFs carry no acceleration)
DEFAULT_JERK = 30.0                  # rad/s^3: used only to shape the safe-stop profile
# the Nextage Open's 15 joints as its controller (hrpsys) orders them: the one joint order on the wire
CONTROLLER_ORDER: tuple[str, ...] = ("CHEST_JOINT0", "HEAD_JOINT0", "HEAD_JOINT1",
                                     *(f"RARM_JOINT{i}" for i in range(6)), *(f"LARM_JOINT{i}" for i in range(6)))


@dataclass(frozen=True)
class JointBounds:
    """One joint: position range (rad), max |velocity| (rad/s), |acceleration| (rad/s^2), |jerk| (rad/s^3)."""

    name: str
    lower: float
    upper: float
    velocity: float
    acceleration: float = HARD_ACCELERATION
    jerk: float = DEFAULT_JERK

    def __post_init__(self) -> None:
        vals = (self.lower, self.upper, self.velocity, self.acceleration, self.jerk)
        if not all(math.isfinite(v) for v in vals):
            raise DriverError(f"joint {self.name}: limits must be finite, got {vals}")
        if self.lower >= self.upper:
            raise DriverError(f"joint {self.name}: lower {self.lower} must be below upper {self.upper}")
        for key in ("velocity", "acceleration", "jerk"):
            if getattr(self, key) <= 0:
                raise DriverError(f"joint {self.name}: {key} limit {getattr(self, key)} must be > 0")


@dataclass(frozen=True)
class RobotLimits:
    """All joints in controller order; arrays are (J,) float64 in that order."""

    joints: tuple[JointBounds, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", tuple(self.joints))
        names = [j.name for j in self.joints]
        if not names:
            raise DriverError("RobotLimits needs at least one joint")
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise DriverError(f"duplicate joint names in limits: {dup}")

    @property
    def names(self) -> tuple[str, ...]:
        """Joint names in controller order."""
        return tuple(j.name for j in self.joints)

    def _arr(self, key: str) -> np.ndarray:
        return np.array([getattr(j, key) for j in self.joints], dtype=np.float64)

    @property
    def lower(self) -> np.ndarray:
        return self._arr("lower")

    @property
    def upper(self) -> np.ndarray:
        return self._arr("upper")

    @property
    def velocity(self) -> np.ndarray:
        return self._arr("velocity")

    @property
    def acceleration(self) -> np.ndarray:
        return self._arr("acceleration")

    @property
    def jerk(self) -> np.ndarray:
        return self._arr("jerk")

    def index(self, names: list[str] | tuple[str, ...]) -> list[int]:
        """Indices of names in controller order; DriverError naming unknown joints and the valid ones."""
        pos = {n: i for i, n in enumerate(self.names)}
        unknown = [n for n in names if n not in pos]
        if unknown:
            raise DriverError(f"unknown joints {unknown}; valid joints: {list(self.names)}")
        return [pos[n] for n in names]

    @classmethod
    def from_urdf(cls, path: str | Path, acceleration: float | dict[str, float] = HARD_ACCELERATION,
                  jerk: float = DEFAULT_JERK, joint_names: list[str] | tuple[str, ...] | None = None) -> "RobotLimits":
        """Revolute/prismatic joints of a URDF, in file order (or joint_names order); acceleration is given
        explicitly."""
        p = Path(path)
        try:
            root = ET.parse(p).getroot()
        except (OSError, ET.ParseError) as exc:
            raise DriverError(f"cannot read URDF {p}: {exc}") from exc
        found: dict[str, JointBounds] = {}
        for j in root.iter("joint"):
            if j.get("type") not in ("revolute", "prismatic"):
                continue
            name, lim = j.get("name"), j.find("limit")
            if lim is None or lim.get("velocity") is None:
                raise DriverError(f"URDF {p}: joint {name} has no <limit ... velocity=...>; "
                                  "every moving joint needs one")
            acc = acceleration.get(name, HARD_ACCELERATION) if isinstance(acceleration, dict) else acceleration
            found[name] = JointBounds(name, float(lim.get("lower", "nan")), float(lim.get("upper", "nan")),
                                      float(lim.get("velocity")), float(acc), float(jerk))
        order = list(joint_names) if joint_names is not None else list(found)
        missing = [n for n in order if n not in found]
        if missing:
            raise DriverError(f"URDF {p} has no moving joints {missing}; it has {list(found)}")
        return cls(tuple(found[n] for n in order))

    @classmethod
    def from_file(cls, path: str | Path) -> "RobotLimits":
        """Limits from JSON or YAML:
        {"joints": [{"name", "lower", "upper", "velocity", "acceleration", "jerk"}, ...]}."""
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as exc:
            raise DriverError(f"cannot read limits file {p}: {exc}") from exc
        try:
            if p.suffix.lower() in (".yaml", ".yml"):
                import yaml
                data = yaml.safe_load(text)
            else:
                data = json.loads(text)
        except Exception as exc:
            raise DriverError(f"limits file {p} is not valid {p.suffix or 'JSON'}: {exc}") from exc
        return cls.from_dict(data, source=str(p))

    @classmethod
    def from_dict(cls, data: object, source: str = "limits") -> "RobotLimits":
        """Limits from the dict form written by to_dict()."""
        if not isinstance(data, dict) or not isinstance(data.get("joints"), list):
            raise DriverError(f"{source}: expected a mapping with a 'joints' list")
        allowed = {"name", "lower", "upper", "velocity", "acceleration", "jerk"}
        joints = []
        for i, j in enumerate(data["joints"]):
            if not isinstance(j, dict) or not {"name", "lower", "upper", "velocity"} <= set(j):
                raise DriverError(f"{source}: joints[{i}] needs name, lower, upper, velocity "
                                  "(optional acceleration, jerk)")
            extra = set(j) - allowed
            if extra:
                raise DriverError(f"{source}: joints[{i}] has unknown keys {sorted(extra)}; allowed {sorted(allowed)}")
            bad = [k for k, v in j.items() if (k == "name") != isinstance(v, str)
                   or k != "name" and (isinstance(v, bool) or not isinstance(v, (int, float)))]
            if bad:
                got = {k: j[k] for k in sorted(bad)}
                raise DriverError(f"{source}: joints[{i}] {sorted(bad)} must be numbers (name: a string); got {got}")
            joints.append(JointBounds(**{k: (v if k == "name" else float(v)) for k, v in j.items()}))
        return cls(tuple(joints))

    def to_dict(self) -> dict:
        """Plain dict (JSON/YAML-ready)."""
        return {"joints": [asdict(j) for j in self.joints]}

    def save(self, path: str | Path) -> None:
        """Write as JSON."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))
