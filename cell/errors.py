"""The cell package's one exception base."""


class CellError(Exception):
    """Bad cell input or a failed cell operation; the message says what was wrong and what would be valid."""


def user_errors() -> tuple[type[Exception], ...]:
    """The packages' exception bases, whose messages are written for the user (any other exception is a bug)."""
    from calibration.errors import CalibrationError      # imported here: `cell --help` stays fast
    from drivers.errors import DriverError
    from perception.errors import PerceptionError
    from planner.errors import PlannerError

    return (CellError, PlannerError, PerceptionError, DriverError, CalibrationError)
