"""The shipped ``adapters`` checkpoint still gives the actions it gave when it was shipped.

The committed inputs (real rendered observations, one known task per benchmark) and actions
are written by ``tests/data/make_adapters_regression.py``; a changed model, encoder,
preprocessing or checkpoint loader shows up here as different actions.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file

from cortexmt.agents import TaskInfo, load_agent
from cortexmt.policies.adapters.agent import DEFAULT_CHECKPOINT

REGRESSION = Path(__file__).parent / "data" / "adapters_regression.safetensors"


@pytest.fixture(scope="module")
def committed():
    with safe_open(str(REGRESSION), "pt") as handle:
        metadata = handle.metadata()
    return load_file(REGRESSION), metadata


def test_regression_data_belongs_to_the_shipped_checkpoint(committed):
    _, metadata = committed
    digest = hashlib.sha256(DEFAULT_CHECKPOINT.read_bytes()).hexdigest()
    assert metadata["checkpoint_sha256"] == digest, (
        "the shipped checkpoint changed: rerun tests/data/make_adapters_regression.py"
    )


def test_shipped_agent_reproduces_its_committed_actions(committed):
    tensors, metadata = committed
    agent = load_agent("adapters")
    for i, task in enumerate(metadata["tasks"].split(",")):
        info = TaskInfo.of(task)
        assert info.known_index == int(tensors["rows"][i])
        agent.reset(info, seeds=[0])
        actions = agent.act(
            {
                "pixels": tensors["frames"][i : i + 1].numpy(),
                "proprio": tensors["proprio"][i : i + 1].numpy(),
            }
        )
        expected = tensors["actions"][i : i + 1].clamp(-1.0, 1.0).numpy()
        # Frames encoded one by one vs batched: float sums in another order.
        np.testing.assert_allclose(actions, expected, atol=1e-4, err_msg=task)
        assert np.abs(expected).max() > 1e-3, "a policy that outputs zeros proves nothing"


def test_batched_forward_matches_the_committed_actions(committed):
    tensors, _ = committed
    policy = load_agent("adapters").policy
    with torch.no_grad():
        actions = policy(
            tensors["frames"], tensors["proprio"], policy.task_embedding(tensors["rows"])
        )
    torch.testing.assert_close(actions, tensors["actions"], atol=1e-5, rtol=1e-4)
