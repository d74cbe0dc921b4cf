"""A folder of images as a perception FrameSource (sorted by file name; stamps are 100 ms apart)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2

from calibration.camera import CameraModel
from cell.errors import CellError
from perception.sources import Frame, FrameSource

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class ImageFolderSource(FrameSource):
    """Images of a folder in name order; `camera` may be None where only pixels are needed (intrinsics)."""

    def __init__(self, folder: str | Path, camera: CameraModel | None = None, period_ns: int = 100_000_000) -> None:
        self.folder, self.camera, self.period_ns = Path(folder), camera, period_ns

    def files(self) -> list[Path]:
        """The image files, sorted by name."""
        if not self.folder.is_dir():
            raise CellError(f"image folder {self.folder} does not exist")
        files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise CellError(f"image folder {self.folder} holds no images ({', '.join(IMAGE_SUFFIXES)})")
        return files

    def frames(self) -> Iterator[Frame]:
        for i, path in enumerate(self.files()):
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise CellError(f"{path} is not a readable image")
            yield Frame(img, i * self.period_ns, self.camera, {"file": str(path)})
