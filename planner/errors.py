"""The planner's one exception base and the structured errors of its recurring input checks."""

from __future__ import annotations


class PlannerError(Exception):
    """Bad planner input or an impossible request; the message says what was wrong and what would be valid."""


def limit_text(joint: str, value: float, lower: float, upper: float) -> str:
    """The one wording of a joint outside its position limits (rad)."""
    return f"joint {joint} = {value:.6f} rad outside [{lower:.6f}, {upper:.6f}]"


class InvalidPose(PlannerError):
    """A pose that is not a finite rigid 4x4 transform; `name` says which pose, `why` what is wrong with it."""

    def __init__(self, name: str, why: str):
        self.name, self.why = name, why
        super().__init__(f"{name} {why}")


class InvalidConfiguration(PlannerError):
    """A configuration of the wrong shape or with NaN/inf; `name` says which, `why` what would be valid."""

    def __init__(self, name: str, why: str):
        self.name, self.why = name, why
        super().__init__(f"{name} {why}")


class JointLimitViolation(PlannerError):
    """A configuration with a joint outside its position limits: the first such joint, its value and limits (rad)."""

    def __init__(self, joint: str, value: float, lower: float, upper: float, name: str = "configuration"):
        self.joint, self.value, self.name = joint, float(value), name
        self.lower, self.upper = float(lower), float(upper)
        super().__init__(f"{name}: {limit_text(joint, value, lower, upper)}")
