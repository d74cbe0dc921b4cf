"""The drivers' one exception base and its few specialisations."""


class DriverError(Exception):
    """Bad driver input, a refused command or a lost robot; the message says what was wrong and what would be valid."""


class TrajectoryRejected(DriverError):
    """The bridge refused a trajectory; `violations` lists every reason it gave."""

    def __init__(self, message: str, violations: list | None = None) -> None:
        super().__init__(message)
        self.violations = list(violations or [])


class ConnectionLost(DriverError):
    """The bridge's liveliness token disappeared (process died, network cut, or lease expired)."""


class NoReply(DriverError):
    """A query got no answer in time: the bridge may still act on it (a trajectory may still start)."""
