"""Built-in agents (installed as ``cortexmt.policies``), registered through the same
``cortexmt.agents`` entry points a third-party package uses."""

from __future__ import annotations

from importlib import import_module

#: The run configuration (a frozen dataclass, importable without torch) of each built-in
#: agent that ``cortexmt-train`` trains, as ``"module:attr"``.
TRAIN_CONFIGS = {
    "adapters": "cortexmt.policies.adapters.configuration_adapters:AdaptersTrainConfig",
    "single-task-cls": (
        "cortexmt.policies.single_task.configuration_single_task:SingleTaskTrainConfig"
    ),
}


def train_config_class(agent: str) -> type:
    """The training configuration class of ``agent`` (one of :data:`TRAIN_CONFIGS`)."""
    if agent not in TRAIN_CONFIGS:
        raise ValueError(
            f"no training configuration for agent {agent!r}; known: {list(TRAIN_CONFIGS)}"
        )
    module, attr = TRAIN_CONFIGS[agent].split(":")
    return getattr(import_module(module), attr)
