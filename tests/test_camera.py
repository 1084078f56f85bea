import cv2
import numpy as np
import pytest

from hw_core.camera import CameraError, OpenCVSource, TestPattern, decode_image, encode_jpeg, open_source


def test_pattern_moves_and_encodes_at_the_configured_size():
    pattern = TestPattern(96, 64)
    a, b = pattern.read(0), pattern.read(5)
    assert a.shape == (64, 96, 3) and np.abs(a.astype(int) - b).mean() > 1.0
    jpeg = encode_jpeg(a, 48, 32, quality=80)
    assert jpeg[:2] == b"\xff\xd8" and decode_image(jpeg).shape == (32, 48, 3)


def test_video_file_plays_and_loops(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for k in range(5):
        writer.write(np.full((48, 64, 3), 40 * k, np.uint8))
    writer.release()
    source = open_source(str(path), 64, 48)
    frames = [source.read(k) for k in range(12)]             # more reads than frames
    assert all(f is not None and f.shape == (48, 64, 3) for f in frames)
    assert frames[0].mean() < frames[4].mean()
    assert abs(float(frames[5].mean()) - float(frames[0].mean())) < 5  # looped back
    source.close()


def test_missing_file_and_unopenable_device_say_what_to_fix(tmp_path):
    with pytest.raises(CameraError, match=r"no such file \(set \[camera\] source\)"):
        OpenCVSource(str(tmp_path / "nope.mp4"))
    with pytest.raises(CameraError, match="could not be opened"):
        OpenCVSource("97")


def test_garbage_is_not_an_image():
    with pytest.raises(CameraError):
        decode_image(b"not an image")
