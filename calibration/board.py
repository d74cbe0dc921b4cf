"""ChArUco board specification: grid, square/marker size, ArUco dictionary, legacy flag; `--board` string parsing."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calibration.errors import CalibrationError

# Canonical dictionary names (OpenCV also has lower-case AprilTag aliases; one spelling each is enough).
DICTIONARIES: dict[str, int] = {
    name: getattr(cv2.aruco, name)
    for name in sorted(dir(cv2.aruco))
    if name.startswith("DICT_") and not any(c.islower() for c in name)
}

_FORMAT = "charuco:<squaresX>x<squaresY>:<square_m>:<marker_m>:<DICT_NAME>[:legacy]"


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board. Board frame M: origin at the outer top-left corner, x right, y down, z into the board."""

    squares_x: int = 7
    squares_y: int = 5
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_4X4_50"
    legacy: bool = False

    def __post_init__(self) -> None:
        if self.squares_x < 2 or self.squares_y < 2:
            raise CalibrationError(f"board needs at least 2x2 squares; got {self.squares_x}x{self.squares_y}")
        if not (0.0 < self.marker_m < self.square_m):
            raise CalibrationError(
                f"board marker size must be in (0, square size {self.square_m} m); got {self.marker_m} m"
            )
        if self.dictionary not in DICTIONARIES:
            raise CalibrationError(
                f"unknown ArUco dictionary {self.dictionary!r}; valid: {', '.join(DICTIONARIES)}"
            )
        n_dict = cv2.aruco.getPredefinedDictionary(DICTIONARIES[self.dictionary]).bytesList.shape[0]
        if self.n_markers > n_dict:
            raise CalibrationError(
                f"a {self.squares_x}x{self.squares_y} board needs {self.n_markers} markers but "
                f"{self.dictionary} has only {n_dict}; use a larger dictionary"
            )

    @property
    def n_markers(self) -> int:
        """Number of ArUco markers on the board (white squares)."""
        return (self.squares_x * self.squares_y) // 2

    @property
    def n_corners(self) -> int:
        """Number of interior chessboard (ChArUco) corners."""
        return (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def size_m(self) -> tuple[float, float]:
        """Board width and height in metres (the chessboard area, without margin)."""
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def cv_dictionary(self) -> cv2.aruco.Dictionary:
        """The OpenCV dictionary object."""
        return cv2.aruco.getPredefinedDictionary(DICTIONARIES[self.dictionary])

    def cv_board(self) -> cv2.aruco.CharucoBoard:
        """A fresh OpenCV CharucoBoard (cheap to build; OpenCV objects are not shared between callers)."""
        board = cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_m, self.marker_m, self.cv_dictionary()
        )
        board.setLegacyPattern(self.legacy)
        return board

    def corners_M(self) -> np.ndarray:
        """Interior chessboard corners (n_corners, 3) in the board frame M, metres, indexed by ChArUco id."""
        return np.asarray(self.cv_board().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)

    def texture(self, px_per_square: int = 100, margin_squares: float = 0.5) -> np.ndarray:
        """Board image (uint8) with a white margin; its outer edges are `outline_M(margin_squares * square_m)`."""
        margin = int(round(margin_squares * px_per_square))
        w, h = self.squares_x * px_per_square, self.squares_y * px_per_square
        img = self.cv_board().generateImage((w, h), marginSize=0, borderBits=1)
        return cv2.copyMakeBorder(img, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255)

    def outline_M(self, margin_m: float = 0.0) -> np.ndarray:
        """Chessboard-area outline (4, 3) in M, TL, TR, BR, BL, grown by `margin_m` on every side."""
        w, h = self.size_m
        m = margin_m
        return np.array([[-m, -m, 0.0], [w + m, -m, 0.0], [w + m, h + m, 0.0], [-m, h + m, 0.0]])

    def to_string(self) -> str:
        """The `--board` string that parses back to this spec."""
        s = f"charuco:{self.squares_x}x{self.squares_y}:{self.square_m:g}:{self.marker_m:g}:{self.dictionary}"
        return s + (":legacy" if self.legacy else "")


def parse_board(spec: str) -> BoardSpec:
    """Parse `charuco:7x5:0.04:0.03:DICT_4X4_50[:legacy]` (sizes in metres) into a BoardSpec."""
    parts = spec.strip().split(":")
    if len(parts) not in (5, 6) or parts[0].lower() != "charuco":
        raise CalibrationError(f"board spec {spec!r} is not of the form {_FORMAT}")
    if len(parts) == 6 and parts[5].lower() != "legacy":
        raise CalibrationError(f"board spec {spec!r}: the optional 6th field must be 'legacy'; got {parts[5]!r}")
    try:
        sx, sy = (int(v) for v in parts[1].lower().split("x"))
        square_m, marker_m = float(parts[2]), float(parts[3])
    except ValueError as exc:
        raise CalibrationError(f"board spec {spec!r} is not of the form {_FORMAT} ({exc})") from None
    if not (np.isfinite(square_m) and np.isfinite(marker_m)):
        raise CalibrationError(f"board spec {spec!r}: square and marker sizes must be finite metres")
    if square_m > 1.0:
        raise CalibrationError(f"board spec {spec!r}: square size {square_m} m looks like millimetres; "
                               "sizes are metres")
    dictionary = parts[4].upper()
    return BoardSpec(sx, sy, square_m, marker_m, dictionary, legacy=len(parts) == 6)
