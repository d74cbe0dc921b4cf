"""The calibration package's one exception base."""


class CalibrationError(Exception):
    """Bad calibration input or result; the message says what was wrong and what would be valid."""
