"""Off-screen frames from a MuJoCo model, with the task's render settings applied.

All three simulators run on MuJoCo, so one renderer serves them: it renders square
frames of ``render_size`` pixels and centre-crops them to ``image_size`` (the paper
scale renders 256 and keeps the central 224, as VC-1's transforms do).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from cortexmt.catalogue import Camera, RenderSettings


def check_image_sizes(image_size: int, render_size: int | None) -> int:
    """Validates the make-time image options and returns the render size."""
    if isinstance(image_size, bool) or not isinstance(image_size, int) or image_size < 8:
        raise ValueError(f"image_size must be an int >= 8, got {image_size!r}")
    if render_size is None:
        return image_size
    if isinstance(render_size, bool) or not isinstance(render_size, int):
        raise ValueError(f"render_size must be an int or None, got {render_size!r}")
    if render_size < image_size:
        raise ValueError(
            f"render_size ({render_size}) must be >= image_size ({image_size}): "
            "frames are centre-cropped, never upscaled"
        )
    return render_size


def free_camera(model: mujoco.MjModel, data: mujoco.MjData, camera: Camera) -> mujoco.MjvCamera:
    """A free camera placed at ``camera.position`` and aimed at the target body's centre."""
    target = data.body(camera.target_body).xpos.copy()
    offset = target - np.asarray(camera.position, dtype=np.float64)
    free = mujoco.MjvCamera()
    free.type = mujoco.mjtCamera.mjCAMERA_FREE
    free.lookat[:] = target
    free.distance = float(np.linalg.norm(offset))
    free.azimuth = math.degrees(math.atan2(offset[1], offset[0]))
    free.elevation = math.degrees(math.atan2(offset[2], math.hypot(offset[0], offset[1])))
    return free


class FrameRenderer:
    """Renders one camera of one model to ``(image_size, image_size, 3)`` uint8 frames."""

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: Camera,
        settings: RenderSettings,
        image_size: int,
        render_size: int | None = None,
    ) -> None:
        self.image_size = image_size
        self.render_size = check_image_sizes(image_size, render_size)
        self._camera = camera
        if settings.msaa_samples is not None:
            # Read when the off-screen buffer is created, so it must be set first.
            model.vis.quality.offsamples = settings.msaa_samples
        for limit in (model.vis.global_.offwidth, model.vis.global_.offheight):
            if self.render_size > limit:
                raise ValueError(
                    f"render_size {self.render_size} exceeds the model's off-screen buffer "
                    f"({model.vis.global_.offwidth}x{model.vis.global_.offheight})"
                )
        self._renderer = mujoco.Renderer(model, height=self.render_size, width=self.render_size)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = settings.shadows
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = settings.reflections
        self._model = model

    def _resolve_camera(self, data: mujoco.MjData) -> mujoco.MjvCamera | int | str:
        camera = self._camera
        if camera.position is not None:
            # The target body may move between resets, so the free camera is aimed each frame.
            return free_camera(self._model, data, camera)
        return camera.name if camera.name is not None else camera.index

    def render(self, data: mujoco.MjData) -> np.ndarray:
        self._renderer.update_scene(data, camera=self._resolve_camera(data))
        return centre_crop(self._renderer.render(), self.image_size)

    def close(self) -> None:
        self._renderer.close()


def centre_crop(frame: np.ndarray, size: int) -> np.ndarray:
    height, width = frame.shape[:2]
    if (height, width) == (size, size):
        return frame
    top, left = (height - size) // 2, (width - size) // 2
    return np.ascontiguousarray(frame[top : top + size, left : left + size])
