"""Off-screen frames from a MuJoCo model, with the task's render settings applied.

All three simulators run on MuJoCo, so one renderer serves them: it renders square
frames of ``render_size`` pixels and centre-crops them to ``image_size`` (the paper
scale renders 256 and keeps the central 224, as VC-1's transforms do).

Processes. With ``MUJOCO_GL=osmesa`` (the default), rendering runs on Mesa's llvmpipe,
whose rasteriser threads belong to one process-wide screen that a ``fork`` does not
copy: a forked child that renders waits for them for ever, even with a GL context of its
own. ``import cortexmt`` therefore sets ``LP_NUM_THREADS=0`` unless you have set it:
llvmpipe then rasterises on the calling thread, which gives the same frames pixel for
pixel (and, on 2 cores at 96-256 px, no slower within run-to-run noise), and
``gym.make_vec(..., vectorization_mode="async")``, an ``AsyncVectorEnv`` or a fork-based
pool work whatever the parent rendered before. If you set ``LP_NUM_THREADS`` to a thread
count, a forked child of a process that has rendered raises a ``RuntimeError`` instead
of hanging: use ``context="spawn"`` (or ``"forkserver"``) there. Renderers are closed
when collected or at interpreter exit, so a script that never calls ``env.close()``
exits without MuJoCo's ``__del__`` errors.

Video. ``gymnasium.wrappers.RecordVideo`` needs moviepy, which CortexMT does not depend
on; ``render_mode="rgb_array"`` gives the latest frame, at ``image_size``, which imageio
(a dependency, with its ffmpeg plugin) writes as a video::

    import gymnasium as gym
    import imageio
    import cortexmt

    env = gym.make("CortexMT/dmc-walker-walk-v0", image_size=256, render_mode="rgb_array")
    env.reset(seed=0)
    frames = [env.render()]                       # (256, 256, 3) uint8
    for _ in range(200):
        observation, reward, terminated, truncated, info = env.step(env.action_space.sample())
        frames.append(env.render())
        if terminated or truncated:
            break
    env.close()
    imageio.mimsave("walker.mp4", frames, fps=env.metadata["render_fps"])

``env.render()`` is the newest frame of the observation (``observation["pixels"][-1]``),
so ``image_size`` is also what the agent sees: for a larger video than the agent's
frames, step a second env made with a larger ``image_size`` (and ``pixels=False``, which
renders only when asked) with the same seed and actions. ``render_size`` does not enlarge
the frames, it only renders more pixels before the centre crop. Sizes divisible by 16
(96, 128, 224, 256) keep imageio's ffmpeg writer from resizing them (it warns when it
does); ``imageio.mimsave("walker.gif", frames, duration=1000 / fps, loop=0)`` writes a GIF.
"""

from __future__ import annotations

import math
import os
import weakref

import mujoco
import numpy as np

from cortexmt.catalogue import Camera, ObservationConfig, RenderSettings

#: The process that created a renderer while llvmpipe rasterised on threads of its own
#: (osmesa with ``LP_NUM_THREADS`` other than 0): its forked children cannot render.
_threaded_osmesa_pid: int | None = None


def _osmesa_threaded() -> bool:
    """Whether renderers made now run on llvmpipe's rasteriser threads."""
    if os.environ.get("MUJOCO_GL", "").strip().lower() != "osmesa":
        return False
    try:
        return int(os.environ.get("LP_NUM_THREADS", "")) != 0
    except ValueError:
        return True  # unset (or unreadable): llvmpipe starts one thread per core


def _check_not_forked_from_threaded_osmesa() -> None:
    if _threaded_osmesa_pid is not None and _threaded_osmesa_pid != os.getpid():
        raise RuntimeError(
            f"this process was forked from process {_threaded_osmesa_pid}, which rendered "
            f"with OSMesa on rasteriser threads (LP_NUM_THREADS="
            f"{os.environ.get('LP_NUM_THREADS', 'unset')}); they do not survive a fork, so "
            "rendering here would hang. Start workers with the 'spawn' or 'forkserver' "
            "context (e.g. gym.make_vec(..., vector_kwargs={'context': 'spawn'})), or leave "
            "LP_NUM_THREADS unset before importing cortexmt (it then defaults to 0)"
        )


def _close_renderer(renderer: mujoco.Renderer, pid: int) -> None:
    """Frees ``renderer``'s GL context; run by a finalizer, at collection or at exit.

    At exit it runs while the GL modules are still loaded (MuJoCo's own ``__del__`` runs
    too late and raises). A forked child leaves a copy it inherited alone while the
    parent's rasteriser threads are missing from it (any GL call would wait for them).
    """
    if pid == os.getpid() or _threaded_osmesa_pid is None:
        renderer.close()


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
    """Renders one camera of one model to ``(image_size, image_size, 3)`` uint8 frames,
    at the ``observation`` scale."""

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: Camera,
        settings: RenderSettings,
        observation: ObservationConfig,
    ) -> None:
        self.image_size = observation.image_size
        self.render_size = observation.render_size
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
        _check_not_forked_from_threaded_osmesa()
        self._renderer = mujoco.Renderer(model, height=self.render_size, width=self.render_size)
        global _threaded_osmesa_pid
        if _threaded_osmesa_pid is None and _osmesa_threaded():
            _threaded_osmesa_pid = os.getpid()
        self._finalizer = weakref.finalize(self, _close_renderer, self._renderer, os.getpid())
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
        _check_not_forked_from_threaded_osmesa()
        self._renderer.update_scene(data, camera=self._resolve_camera(data))
        return centre_crop(self._renderer.render(), self.image_size)

    def segment(self, data: mujoco.MjData) -> np.ndarray:
        """What each pixel of :meth:`render`'s frame shows: ``(image_size, image_size, 2)``
        int32, the object's id and its ``mjtObj`` type (a geom, a site), ``-1`` for the
        background. The same renderer, camera and crop as the frame, so a mask made from it
        covers the frame's pixels exactly (masks of task objects, say)."""
        _check_not_forked_from_threaded_osmesa()
        self._renderer.update_scene(data, camera=self._resolve_camera(data))
        self._renderer.enable_segmentation_rendering()
        try:
            ids = self._renderer.render()
        finally:
            self._renderer.disable_segmentation_rendering()
        return centre_crop(ids, self.image_size)

    def close(self) -> None:
        self._finalizer()  # closes once; later calls do nothing


def centre_crop(frame: np.ndarray, size: int) -> np.ndarray:
    height, width = frame.shape[:2]
    if (height, width) == (size, size):
        return frame
    top, left = (height - size) // 2, (width - size) // 2
    return np.ascontiguousarray(frame[top : top + size, left : left + size])
