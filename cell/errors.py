"""The cell package's one exception base."""


class CellError(Exception):
    """Bad cell input or a failed cell operation; the message says what was wrong and what would be valid."""
