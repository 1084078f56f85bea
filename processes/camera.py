"""Camera process: capture → JPEG → `camera/<name>/image`, stamped at capture."""

import sys

from hw_core import topics
from hw_core.camera import CameraError, encode_jpeg, open_source
from hw_core.clock import mono_s
from hw_core.runtime import ProcessRuntime, process_args
from schemas import CompressedImage


def main(argv=None) -> int:
    cfg, _ = process_args("camera", argv)
    cam = cfg.camera
    with ProcessRuntime("camera", cfg) as rt:
        try:
            source = open_source(cam.source, cam.width, cam.height)
        except CameraError as exc:
            rt.set_health("error", str(exc))
            rt.heartbeat(force=True)
            rt.log.error("%s", exc)
            return 2
        pub = rt.transport.publisher(topics.camera_image(cam.name))
        last_frame = mono_s()
        frames = 0
        for cycle in rt.loop(cam.fps):
            frame = source.read(frames)
            if frame is None:
                silent = mono_s() - last_frame
                if silent > cam.reopen_after_s:
                    rt.set_health("error", f"camera {cam.name}: no frame for {silent:.1f} s "
                                           f"from {cam.source!r}; reopening")
                    try:
                        source.open()
                    except CameraError as exc:
                        rt.set_health("error", str(exc))
                    last_frame = mono_s()
                continue
            last_frame = mono_s()
            rt.set_health("ok")
            jpeg = encode_jpeg(frame, cam.width, cam.height, cam.jpeg_quality)
            pub.put(CompressedImage(camera=cam.name, format="jpeg", width=cam.width,
                                    height=cam.height, frame_index=frames, data=jpeg))
            frames += 1
        if hasattr(source, "close"):
            source.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
