"""The perception package's one exception base."""


class PerceptionError(Exception):
    """Bad perception input or an unusable observation; the message says what was wrong and what would be valid."""
