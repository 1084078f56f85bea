"""The head camera's images, anti-aliased by supersampling.

One offscreen MuJoCo renderer draws the view at SUPERSAMPLE x the largest requested size; each
requested size is an area-average downsample of it (so a 64 px image averages 4 x 4 rendered
pixels per pixel when 128 is also asked for). On a CPU (llvmpipe) this costs ~5 ms for both 128
and 64 together, about what 4x multisampling costs for one size. Shadows and reflections are off
(DEPENDENCY_NOTES.md). Images are RGB uint8. A renderer holds a GL context: use it from the
thread that made it.
"""

from __future__ import annotations

import cv2
import hw_core.sim  # noqa: F401  (chooses the GL backend before mujoco loads)
import mujoco
import numpy as np

from hw_core.sim.scene import HEAD_CAMERA

SUPERSAMPLE = 2


class SceneRenderer:
    def __init__(self, model: mujoco.MjModel, sizes=(128, 64), camera: str = HEAD_CAMERA,
                 supersample: int = SUPERSAMPLE):
        if not sizes:
            raise ValueError("SceneRenderer needs at least one image size")
        self.camera = camera
        self.sizes = tuple(int(s) for s in sizes)
        self.render_size = supersample * max(self.sizes)
        self._renderer = mujoco.Renderer(model, self.render_size, self.render_size)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False

    def render_all(self, data: mujoco.MjData) -> dict[int, np.ndarray]:
        """{size: (size, size, 3) uint8 RGB} of the camera's view of `data`, every size."""
        self._renderer.update_scene(data, camera=self.camera)
        full = self._renderer.render()
        return {s: (full.copy() if s == self.render_size
                    else cv2.resize(full, (s, s), interpolation=cv2.INTER_AREA)) for s in self.sizes}

    def render(self, data: mujoco.MjData, size: int) -> np.ndarray:
        """One size (one of `sizes`)."""
        if size not in self.sizes:
            raise ValueError(f"no image size {size}; sizes: {self.sizes}")
        return self.render_all(data)[size]

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
