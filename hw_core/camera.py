"""Camera sources and JPEG encoding (OpenCV). No zenoh here: the camera process wires it.

Sources: "pattern" (a built-in moving test pattern for rigs with no camera), a device index
("0"), a video file (looped), or a URL (rtsp://, http://…).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np


class CameraError(RuntimeError):
    pass


class TestPattern:
    """A moving pattern that makes frame drops and freezes visible: a sweeping bar, an
    orbiting disc and the frame number."""

    __test__ = False  # not a pytest test class, despite its name

    def __init__(self, width: int, height: int):
        self.width, self.height = width, height
        y, x = np.mgrid[0:height, 0:width]
        self._base = np.stack([x * 255 // max(1, width - 1), y * 255 // max(1, height - 1),
                               np.full_like(x, 96)], axis=-1).astype(np.uint8)

    def read(self, index: int) -> np.ndarray:
        frame = self._base.copy()
        w, h = self.width, self.height
        bar = int((index * 3) % w)
        frame[:, max(0, bar - 2):bar + 2] = (255, 255, 255)
        angle = index * 2 * math.pi / 50
        center = (int(w / 2 + w / 4 * math.cos(angle)), int(h / 2 + h / 4 * math.sin(angle)))
        cv2.circle(frame, center, max(2, min(w, h) // 10), (0, 0, 255), -1)
        cv2.putText(frame, str(index), (2, h - 4), cv2.FONT_HERSHEY_SIMPLEX,
                    max(0.25, h / 256), (0, 0, 0), 1, cv2.LINE_AA)
        return frame


class OpenCVSource:
    """A device index, a video file or a URL through cv2.VideoCapture."""

    def __init__(self, source: str):
        self.source = source
        self.is_file = not source.isdigit() and "://" not in source
        if self.is_file and not Path(source).exists():
            raise CameraError(f"camera source {source!r}: no such file (set [camera] source)")
        self._cap = None
        self.open()

    def open(self) -> None:
        if self._cap is not None:
            self._cap.release()
        target = int(self.source) if self.source.isdigit() else self.source
        cap = cv2.VideoCapture(target)
        if not cap.isOpened():
            cap.release()
            raise CameraError(f"camera source {self.source!r} could not be opened "
                              f"(check the device index, file or URL in [camera] source)")
        self._cap = cap

    def read(self, index: int) -> np.ndarray | None:
        ok, frame = self._cap.read()
        if not ok and self.is_file:  # a recorded video plays in a loop
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = self._cap.read()
        return frame if ok else None

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()


def open_source(source: str, width: int, height: int):
    if source == "pattern":
        return TestPattern(width, height)
    return OpenCVSource(source)


def encode_jpeg(frame: np.ndarray, width: int, height: int, quality: int) -> bytes:
    """Resize (if needed) a BGR frame and encode it as JPEG."""
    if frame.shape[1] != width or frame.shape[0] != height:
        frame = cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise CameraError("JPEG encoding failed")
    return buf.tobytes()


def decode_image(data: bytes) -> np.ndarray:
    """JPEG/PNG bytes → BGR array; CameraError when the bytes are not an image."""
    frame = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if frame is None:
        raise CameraError("bytes do not decode as an image")
    return frame
