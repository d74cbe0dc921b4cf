"""The planner's one exception base."""


class PlannerError(Exception):
    """Bad planner input or an impossible request; the message says what was wrong and what would be valid."""
