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

GL backend. MuJoCo reads ``MUJOCO_GL`` once, when it is first imported; ``import cortexmt``
sets it to ``osmesa`` if unset. A script that imports mujoco first (directly, or through
gymnasium_robotics, dm_control or metaworld) with ``MUJOCO_GL`` unset has MuJoCo's windowed
backend (GLFW), which needs a display. The backend is therefore checked where the first
renderer is made (:func:`use_requested_gl_backend`): if MuJoCo loaded another backend than
``MUJOCO_GL`` names (``osmesa`` or ``egl``), the named one is loaded then, which is still
possible as long as no other code has loaded PyOpenGL for another platform; otherwise a
:class:`GLBackendError` says in one line what to set. Every import order renders the same
frames.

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

import atexit
import importlib
import math
import os
import sys
import weakref

import mujoco
import numpy as np

from cortexmt.catalogue import Camera, ObservationConfig, RenderSettings

#: The process that created a renderer while llvmpipe rasterised on threads of its own
#: (osmesa with ``LP_NUM_THREADS`` other than 0): its forked children cannot render.
_threaded_osmesa_pid: int | None = None


#: The headless backends MuJoCo can load after its import: ``MUJOCO_GL`` value -> the
#: PyOpenGL platform (``PYOPENGL_PLATFORM``) it runs on.
HEADLESS_GL_PLATFORMS = {"osmesa": "osmesa", "egl": "egl"}
#: The loaded PyOpenGL platforms (their modules' names) each backend works beside: PyOpenGL 4
#: serves EGL from its Linux platform, which serves GLX too.
_COMPATIBLE_PLATFORMS = {"osmesa": {"osmesa"}, "egl": {"egl", "linux"}}


class GLBackendError(RuntimeError):
    """The GL backend ``MUJOCO_GL`` names cannot be loaded in this process."""


def _loaded_gl_backend() -> str | None:
    """The backend MuJoCo renders with now (``glfw``, ``osmesa``, ``egl``, ...), ``None`` if
    it loaded none (``MUJOCO_GL=disable``)."""
    from mujoco import gl_context

    context = gl_context.GLContext
    return None if context is None else context.__module__.rpartition(".")[2]


def _loaded_pyopengl_platform() -> str | None:
    """The platform PyOpenGL was loaded for (``osmesa``, ``egl``, ``linux`` for GLX, ...);
    ``None`` while PyOpenGL is not loaded, when any platform can still be chosen."""
    module = sys.modules.get("OpenGL.platform")
    platform = getattr(module, "PLATFORM", None)
    return None if platform is None else type(platform).__module__.rpartition(".")[2]


def use_requested_gl_backend() -> None:
    """Makes ``mujoco.Renderer`` use the headless backend ``MUJOCO_GL`` names, if MuJoCo
    loaded another one when it was imported (it reads ``MUJOCO_GL`` only then). Any other
    value of ``MUJOCO_GL`` (``glfw``, ``glx``, ...) is the user's choice and left alone.

    Raises :class:`GLBackendError` where the backend can no longer be loaded: PyOpenGL is
    already loaded for another platform, ``PYOPENGL_PLATFORM`` names another one, or the
    backend's GL library is missing."""
    wanted = os.environ.get("MUJOCO_GL", "").strip().lower()
    platform = HEADLESS_GL_PLATFORMS.get(wanted)
    loaded = _loaded_gl_backend()
    if platform is None or loaded == wanted:
        return
    fix = (
        f"set MUJOCO_GL={wanted} (and PYOPENGL_PLATFORM={platform}) in the environment before "
        "Python starts, e.g. `export MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa`"
    )
    chosen = os.environ.get("PYOPENGL_PLATFORM", platform).strip().lower()
    loaded_platform = _loaded_pyopengl_platform()
    if chosen != platform or loaded_platform not in {None, *_COMPATIBLE_PLATFORMS[wanted]}:
        raise GLBackendError(
            f"cannot render headless: MuJoCo was imported before MUJOCO_GL={wanted} was set "
            f"(it loaded its {loaded or 'disabled'!r} GL backend) and PyOpenGL is set for the "
            f"{loaded_platform or chosen!r} platform, not {platform!r}; {fix}"
        )
    os.environ["PYOPENGL_PLATFORM"] = platform
    try:
        backend = importlib.import_module(f"mujoco.{wanted}")
    except (ImportError, AttributeError, OSError) as error:
        library = "Mesa's OSMesa (Debian: libosmesa6)" if wanted == "osmesa" else "libEGL"
        raise GLBackendError(
            f"cannot load MuJoCo's {wanted!r} GL backend ({error}); it needs {library}, "
            "see docs/install.md"
        ) from None
    from mujoco import gl_context

    gl_context.GLContext = backend.GLContext  # what mujoco.Renderer makes its context with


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


#: The renderers not yet closed, for :func:`_close_open_renderers` at exit.
_open_renderers: weakref.WeakSet[FrameRenderer] = weakref.WeakSet()
_closing_at_exit = False


def _close_open_renderers() -> None:
    for renderer in list(_open_renderers):
        renderer.close()


def _close_at_exit_before_the_gl_backend() -> None:
    """Closes open renderers at exit before the GL backend's own exit hook runs (EGL's
    ``eglTerminate``, registered when the first context is made; after it, freeing a
    context raises): exit hooks run last registered first, so this one is registered once
    the first context exists."""
    global _closing_at_exit
    if not _closing_at_exit:
        atexit.register(_close_open_renderers)
        _closing_at_exit = True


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
        use_requested_gl_backend()
        self._renderer = mujoco.Renderer(model, height=self.render_size, width=self.render_size)
        global _threaded_osmesa_pid
        if _threaded_osmesa_pid is None and _osmesa_threaded():
            _threaded_osmesa_pid = os.getpid()
        self._finalizer = weakref.finalize(self, _close_renderer, self._renderer, os.getpid())
        _open_renderers.add(self)
        _close_at_exit_before_the_gl_backend()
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
