"""Held-out frames, each with the pixel mask of its task's objects.

*Held out* means no checkpoint trained on them: demonstrations use reset seeds below 400,
so the frames here come from the task's expert playing **validation** seeds (400+i,
:data:`cortexmt.evaluation.FIRST_SEED`). The expert plays through
:func:`cortexmt.collection.record_episode`, the way demonstrations are recorded; its actions
are then replayed in an env at the same scale (the encoder's input:
:class:`~cortexmt.catalogue.ObservationConfig`), which renders, at the chosen steps only,
the frame the encoder receives and its segmentation (:meth:`SimulatorEnv.segmentation`: the same
renderer, camera and crop). A mask pixel is therefore exactly an input pixel.

Which objects matter is a per-task fact of the simulator's model: :data:`TASK_OBJECTS`,
the one table of them (bodies, with every body below them, and sites).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cortexmt.catalogue import ObservationConfig, TaskSpec, get_task
from cortexmt.collection import ExpertFactory, record_episode
from cortexmt.evaluation import FIRST_SEED
from cortexmt.viz import VizError


@dataclass(frozen=True)
class TaskObjects:
    """What a task is about, by name in its MuJoCo model."""

    #: Bodies whose geoms (and those of every body below them) are the task's objects.
    bodies: tuple[str, ...] = ()
    #: Sites drawn in the frame that are part of it (Adroit relocate's target ball).
    sites: tuple[str, ...] = ()
    why: str = ""


#: The objects a policy must look at, per task: what it manipulates and where that goes.
#: The robot itself is left out: the question is whether features attend to the objects.
TASK_OBJECTS: dict[str, TaskObjects] = {
    "metaworld-assembly": TaskObjects(("RoundNut", "peg"), why="the nut with its handle; the peg"),
    "metaworld-bin-picking": TaskObjects(("objA", "binB"), why="the puck; the bin it goes to"),
    "metaworld-button-press-topdown": TaskObjects(("button",), why="the button"),
    "metaworld-drawer-open": TaskObjects(("drawer_link",), why="the drawer and its handle"),
    "metaworld-hammer": TaskObjects(("hammerbody", "nail_link"), why="the hammer; the nail"),
    "adroit-pen": TaskObjects(("Object", "target"), why="the pen; the goal pen"),
    "adroit-relocate": TaskObjects(("Object",), ("target",), why="the ball; the target"),
}


def task_objects(task: str) -> TaskObjects:
    name = get_task(task).name
    if name not in TASK_OBJECTS:
        raise VizError(
            f"no task objects are defined for {name} (defined for: {', '.join(TASK_OBJECTS)}); "
            "add its bodies to TASK_OBJECTS in cortexmt/viz/frames.py"
        )
    return TASK_OBJECTS[name]


@dataclass
class HeldOutFrame:
    seed: int
    step: int
    #: ``(H, W, 3)`` uint8, as the encoder receives it.
    frame: np.ndarray
    #: ``(H, W)`` bool: the pixels that show the task's objects.
    mask: np.ndarray


def default_steps(end: int, count: int = 4) -> tuple[int, ...]:
    """``count`` steps spread over steps 0..``end`` (the middles of equal parts)."""
    return tuple(sorted({round(end * (i + 0.5) / count) for i in range(count)}))


def active_end(episode: dict[str, np.ndarray]) -> int:
    """The step of the expert's first success, or the episode's last step without one: the
    experts hold still once they succeed (MetaWorld's keep their success to the last step),
    so frames after it repeat one another and tell nothing about the approach."""
    success = np.asarray(episode["success"], dtype=bool)
    return int(success.argmax()) if success.any() else len(success) - 1


def object_mask(model, segmentation: np.ndarray, objects: TaskObjects) -> np.ndarray:
    """``(H, W)`` bool from a segmentation ``(H, W, 2)`` (object id, ``mjtObj`` type)."""
    import mujoco

    try:
        roots = {model.body(name).id for name in objects.bodies}
        sites = [model.site(name).id for name in objects.sites]
    except KeyError as error:
        raise VizError(f"the task's model has no {error.args[0]}") from None
    in_tree = np.zeros(model.nbody, bool)
    for body in range(model.nbody):  # MuJoCo numbers a parent before its children
        in_tree[body] = body in roots or (body > 0 and in_tree[model.body_parentid[body]])
    geoms = np.flatnonzero(in_tree[model.geom_bodyid])
    ids, types = segmentation[..., 0], segmentation[..., 1]
    is_geom = (types == mujoco.mjtObj.mjOBJ_GEOM) & np.isin(ids, geoms)
    return is_geom | ((types == mujoco.mjtObj.mjOBJ_SITE) & np.isin(ids, sites))


def held_out_frames(
    task: str,
    episodes: int,
    steps: Sequence[int] | None,
    observation: ObservationConfig,
    make_expert: ExpertFactory,
    progress: bool = False,
    count: int = 4,
) -> list[HeldOutFrame]:
    """Frames at ``steps`` of the expert's episodes on the first ``episodes`` validation
    seeds, with their object masks, in (seed, step) order. ``steps=None``: ``count`` steps
    spread over each episode up to the expert's first success (:func:`active_end`)."""
    from tqdm import tqdm

    spec = get_task(task)
    objects = task_objects(spec.name)
    if steps is not None and (not steps or any(not 0 <= s <= spec.horizon for s in steps)):
        raise VizError(f"steps must be in 0..{spec.horizon} for {spec.name}, got {list(steps)}")
    if not 1 <= episodes <= 100:  # the validation split is seeds 400..499
        raise VizError(f"episodes must be in 1..100 (seeds stay in the split), got {episodes}")
    seeds = [FIRST_SEED["val"] + i for i in range(episodes)]
    frames: list[HeldOutFrame] = []
    for seed in tqdm(seeds, desc=f"{spec.name}: expert episodes", disable=not progress):
        episode = record_episode(spec, seed, observation, make_expert)
        chosen = sorted(set(steps)) if steps else list(default_steps(active_end(episode), count))
        replayed = _replay(spec, seed, episode["actions"], chosen, observation, objects)
        for step, (frame, mask) in replayed.items():
            if not np.array_equal(frame, episode["frames"][step]):
                raise VizError(
                    f"{spec.name} seed {seed}: replaying the expert's actions gave another frame "
                    f"at step {step}; the simulator is not deterministic here"
                )
            frames.append(HeldOutFrame(seed, step, frame, mask))
    return frames


def _replay(
    spec: TaskSpec,
    seed: int,
    actions: np.ndarray,
    steps: list[int],
    observation: ObservationConfig,
    objects: TaskObjects,
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Frame and mask at each of ``steps`` (sorted) of the episode ``actions`` make; only
    those are rendered (``pixels=False``)."""
    import gymnasium as gym

    env = gym.make(spec.env_id, observation=observation, pixels=False, render_mode="rgb_array")
    try:
        env.reset(seed=seed)
        backend = env.unwrapped
        found = {}
        for step in range(steps[-1] + 1):
            if step in steps:
                mask = object_mask(backend.mujoco_model, backend.segmentation(), objects)
                found[step] = (env.render().copy(), mask)
            if step < steps[-1]:
                env.step(actions[step])  # recorded padded to the unified 30 components
        return found
    finally:
        env.close()
