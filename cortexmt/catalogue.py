"""The task catalogue: one frozen spec per task, subsets derived from tags.

Nothing here imports a simulator, so `import cortexmt` stays cheap; each spec names
its backend as a lazy ``"module:attr"`` string that is resolved only when the task
is made.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Literal

#: Every task's action is padded to this size: the largest native action (Adroit relocate).
ACTION_SIZE = 30
#: Every task's proprioception is zero-padded to this size.
PROPRIO_SIZE = 30
#: Frames per observation, oldest first.
FRAME_STACK = 3
#: The cpu-scale image size (pixels per side).
DEFAULT_IMAGE_SIZE = 96

Benchmark = Literal["adroit", "dmc", "metaworld"]
Setting = Literal["known", "unknown"]
BENCHMARKS: tuple[Benchmark, ...] = ("adroit", "dmc", "metaworld")
SETTINGS: tuple[Setting, ...] = ("known", "unknown")


@dataclass(frozen=True)
class RenderSettings:
    """Renderer settings that change the images, so they are part of a task's definition.

    The defaults turn off what costs most on a CPU and changes the pictures least:
    shadows, reflections and multisample anti-aliasing (together ~10x faster with
    OSMesa at 96 px). ``stock()`` keeps what the simulator's model asks for.
    """

    shadows: bool = False
    reflections: bool = False
    #: Off-screen MSAA samples (``model.vis.quality.offsamples``); ``None`` keeps the model's.
    msaa_samples: int | None = 0

    @classmethod
    def stock(cls) -> RenderSettings:
        return cls(shadows=True, reflections=True, msaa_samples=None)


#: The smallest frame side accepted: below it the frames show the scene no longer.
MIN_IMAGE_SIZE = 8


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True)
class ObservationConfig:
    """The scale of the frames agents see: rendered at ``render_size`` pixels a side, then
    centre-cropped to ``image_size`` (VC-1's transform at the paper scale: 256 -> 224).

    One value for every stage that touches frames (env, collection, datasets, training,
    evaluation, results files), so a run at one scale is never mistaken for another.
    ``render_size=None`` means no crop (it becomes ``image_size``).
    """

    image_size: int = DEFAULT_IMAGE_SIZE
    render_size: int | None = None

    def __post_init__(self) -> None:
        if not _is_int(self.image_size) or self.image_size < MIN_IMAGE_SIZE:
            raise ValueError(
                f"image_size must be an int >= {MIN_IMAGE_SIZE}, got {self.image_size!r}"
            )
        if self.render_size is None:
            object.__setattr__(self, "render_size", self.image_size)
        elif not _is_int(self.render_size):
            raise ValueError(
                f"render_size must be an int or None (no crop), got {self.render_size!r}"
            )
        elif self.render_size < self.image_size:
            raise ValueError(
                f"render_size ({self.render_size}) must be >= image_size ({self.image_size}): "
                "frames are centre-cropped, never upscaled"
            )

    @property
    def crops(self) -> bool:
        return self.render_size != self.image_size

    @property
    def label(self) -> str:
        """``96px``, or ``224px from 256`` where frames are cropped: tables and dataset ids."""
        size = f"{self.image_size}px"
        return f"{size} from {self.render_size}" if self.crops else size

    def __str__(self) -> str:
        return self.label

    def command_line(self) -> list[str]:
        """The options that give this scale to ``cortexmt-collect``, ``-train`` and ``-eval``."""
        options = ["--image-size", str(self.image_size)]
        return options + (["--render-size", str(self.render_size)] if self.crops else [])


#: The cpu scale: 96 px, rendered at 96 (no crop).
DEFAULT_OBSERVATION = ObservationConfig()


@dataclass(frozen=True)
class Camera:
    """A named or numbered model camera, or a free camera at ``position`` aimed at ``target_body``.

    ``label`` names a free camera in tables. (MetaWorld v3's own ``corner*`` cameras
    render upside down; CortexMT uses none of them.)
    """

    name: str | None = None
    index: int | None = None
    position: tuple[float, float, float] | None = None
    target_body: str | None = None
    label: str | None = None

    def __post_init__(self) -> None:
        given = sum(x is not None for x in (self.name, self.index, self.position))
        if given != 1 or (self.position is None) != (self.target_body is None):
            raise ValueError(
                "Camera needs exactly one of name, index or position (with target_body), "
                f"got {self}"
            )

    def describe(self) -> str:
        if self.name is not None:
            return self.name
        if self.index is not None:
            return f"camera {self.index}"
        return f"{self.label or 'free'} (free camera, {self.position} -> {self.target_body})"


@dataclass(frozen=True)
class Metric:
    """How one episode is scored on a 0-100 scale.

    - ``last_step_success``: 100 if the task is solved at the last step (MetaWorld, paper rule).
    - ``success_steps``: 100 if solved on more than ``min_success_steps`` steps (Adroit).
    - ``scaled_return``: the episode return divided by ``return_divisor`` (DMC: 1000 max -> 100).
    """

    kind: Literal["last_step_success", "success_steps", "scaled_return"]
    min_success_steps: int | None = None
    return_divisor: float | None = None

    def __post_init__(self) -> None:
        if (self.kind == "success_steps") != (self.min_success_steps is not None):
            raise ValueError(f"min_success_steps goes with kind 'success_steps' only: {self}")
        if (self.kind == "scaled_return") != (self.return_divisor is not None):
            raise ValueError(f"return_divisor goes with kind 'scaled_return' only: {self}")

    def describe(self) -> str:
        if self.kind == "last_step_success":
            return "100 x success at last step"
        if self.kind == "success_steps":
            return f"100 if success on > {self.min_success_steps} steps"
        return f"return / {self.return_divisor:g}"


@dataclass(frozen=True)
class TaskSpec:
    """Everything that defines one CortexMT task; the unified env is built from it alone."""

    name: str
    benchmark: Benchmark
    setting: Setting
    #: The simulator's own name for the task (MetaWorld env name, ``domain/task``, gym id).
    native_task: str
    action_dim: int
    proprio_dim: int
    horizon: int
    camera: Camera
    metric: Metric
    #: ``"module:attr"`` of the backend env class, imported only when the task is made.
    backend: str
    #: Simulator steps per agent step (the reward is summed over them).
    action_repeat: int = 1
    render: RenderSettings = field(default_factory=RenderSettings)
    extra_tags: frozenset[str] = frozenset()
    #: Expert demonstrations per task in the benchmark's protocol: what ``cortexmt-collect``
    #: records and training reads by default (known tasks), or what few-shot adaptation reads
    #: by default (unseen tasks). CortexBench's imitation configurations, which the paper
    #: trained on, use 100 for Adroit and DMC and 25 for MetaWorld.
    demos: int = 25

    def __post_init__(self) -> None:
        if self.benchmark not in BENCHMARKS:
            raise ValueError(f"benchmark must be one of {BENCHMARKS}, got {self.benchmark!r}")
        if self.setting not in SETTINGS:
            raise ValueError(f"setting must be one of {SETTINGS}, got {self.setting!r}")
        if not 0 < self.action_dim <= ACTION_SIZE:
            raise ValueError(f"action_dim must be in 1..{ACTION_SIZE}, got {self.action_dim}")
        if not 0 <= self.proprio_dim <= PROPRIO_SIZE:
            raise ValueError(f"proprio_dim must be in 0..{PROPRIO_SIZE}, got {self.proprio_dim}")
        if not self.name.startswith(f"{self.benchmark}-"):
            raise ValueError(f"task name must start with '{self.benchmark}-', got {self.name!r}")
        if not _is_int(self.demos) or self.demos < 1:
            raise ValueError(f"demos must be an int >= 1, got {self.demos!r}")

    @property
    def env_id(self) -> str:
        return f"CortexMT/{self.name}-v0"

    @property
    def tags(self) -> frozenset[str]:
        return frozenset({self.benchmark, self.setting}) | self.extra_tags

    @property
    def action_mask(self) -> tuple[bool, ...]:
        """Which of the padded action's components the task uses (the first ``action_dim``)."""
        return tuple(i < self.action_dim for i in range(ACTION_SIZE))


class Catalogue:
    """An ordered set of task specs; order is registration order and defines task indices."""

    def __init__(self) -> None:
        self._specs: dict[str, TaskSpec] = {}

    def add(self, spec: TaskSpec) -> TaskSpec:
        if spec.name in self._specs:
            raise ValueError(f"task {spec.name!r} is already in the catalogue")
        self._specs[spec.name] = spec
        return spec

    def __iter__(self) -> Iterator[TaskSpec]:
        return iter(self._specs.values())

    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def get(self, name_or_id: str) -> TaskSpec:
        """Looks a task up by name (``metaworld-assembly``) or env id (``CortexMT/...-v0``)."""
        name = name_or_id.removeprefix("CortexMT/").removesuffix("-v0")
        try:
            return self._specs[name]
        except KeyError:
            raise KeyError(
                f"unknown CortexMT task {name_or_id!r}; known tasks: {', '.join(self._specs)} "
                "(or run `cortexmt-tasks`)"
            ) from None

    def select(self, *tags: str) -> list[TaskSpec]:
        """The tasks that carry every one of ``tags``, in catalogue order."""
        every_tag = set().union(*(spec.tags for spec in self))
        unknown = set(tags) - every_tag
        if unknown:
            raise ValueError(f"unknown tags {sorted(unknown)}; tags in use: {sorted(every_tag)}")
        return [spec for spec in self if set(tags) <= spec.tags]

    def resolve(self, selection: Iterable[str]) -> list[TaskSpec]:
        """Tasks from a command line: tags (``known``, ``dmc``, ...) or names / env ids."""
        every_tag = set().union(*(spec.tags for spec in self))
        specs: list[TaskSpec] = []
        for item in selection:
            specs.extend(self.select(item) if item in every_tag else [self.get(item)])
        return list(dict.fromkeys(specs))

    def index(self, name: str, among: Iterable[TaskSpec] | None = None) -> int:
        """Position of a task among ``among`` (default: the known tasks): its embedding row."""
        names = [spec.name for spec in (self.select("known") if among is None else among)]
        spec = self.get(name)
        if spec.name not in names:
            raise ValueError(f"task {spec.name!r} is not among {names}")
        return names.index(spec.name)


# --- the 27 tasks -------------------------------------------------------------------------

CATALOGUE = Catalogue()

_ADROIT = "cortexmt.envs.adroit:AdroitEnv"
_DMC = "cortexmt.envs.dmc:DMCEnv"
_METAWORLD = "cortexmt.envs.metaworld:MetaWorldEnv"

#: CortexBench's MetaWorld view (``top_cap2``), which MetaWorld v3 does not define.
METAWORLD_CAMERA = Camera(position=(0.0, 0.9, 0.6), target_body="tablelink", label="top_cap2")
_METAWORLD_METRIC = Metric("last_step_success")

for _task, _action_dim, _horizon, _min_steps in (("pen", 24, 100, 20), ("relocate", 30, 200, 25)):
    CATALOGUE.add(
        TaskSpec(
            name=f"adroit-{_task}",
            benchmark="adroit",
            setting="known",
            native_task=f"AdroitHand{_task.capitalize()}-v1",
            action_dim=_action_dim,
            proprio_dim=_action_dim,  # hand qpos[:24] / qpos[:30], as CortexBench
            horizon=_horizon,
            camera=Camera(name="vil_camera"),
            metric=Metric("success_steps", min_success_steps=_min_steps),
            backend=_ADROIT,
            demos=100,
        )
    )

for _domain, _task, _action_dim in (
    ("walker", "stand", 6),
    ("walker", "walk", 6),
    ("reacher", "easy", 2),
    ("cheetah", "run", 6),
    ("finger", "spin", 2),
):
    CATALOGUE.add(
        TaskSpec(
            name=f"dmc-{_domain}-{_task}",
            benchmark="dmc",
            setting="known",
            native_task=f"{_domain}/{_task}",
            action_dim=_action_dim,
            proprio_dim=0,
            horizon=500,  # 1000 control steps at action repeat 2
            camera=Camera(index=0),
            metric=Metric("scaled_return", return_divisor=10.0),
            backend=_DMC,
            action_repeat=2,
            demos=100,
        )
    )

for _setting, _tasks in (
    ("known", ("assembly", "bin-picking", "button-press-topdown", "drawer-open", "hammer")),
    (
        "unknown",
        (
            "button-press-wall",
            "button-press-topdown-wall",
            "faucet-open",
            "faucet-close",
            "door-open",
            "door-close",
            "drawer-close",
            "window-close",
            "peg-insert-side",
            "plate-slide",
            "plate-slide-back",
            "plate-slide-back-side",
            "handle-press",
            "handle-press-side",
            "push-back",
        ),
    ),
):
    for _task in _tasks:
        CATALOGUE.add(
            TaskSpec(
                name=f"metaworld-{_task}",
                benchmark="metaworld",
                setting=_setting,
                native_task=f"{_task}-v3",
                action_dim=4,
                proprio_dim=4,  # hand xyz + gripper opening: obs[:4]
                horizon=500,
                camera=METAWORLD_CAMERA,
                metric=_METAWORLD_METRIC,
                backend=_METAWORLD,
                # known: CortexBench's 25; unseen: the paper's few-shot setting, 5 demos
                demos=25 if _setting == "known" else 5,
            )
        )


def get_task(name_or_id: str) -> TaskSpec:
    return CATALOGUE.get(name_or_id)


def select_tasks(*tags: str) -> list[TaskSpec]:
    return CATALOGUE.select(*tags)


def known_task_names() -> tuple[str, ...]:
    """The 12 known tasks' names, in catalogue order (the order of the task embeddings)."""
    return tuple(spec.name for spec in CATALOGUE.select("known"))
