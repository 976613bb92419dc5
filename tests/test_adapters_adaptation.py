"""Few-shot adaptation of the adapter policy: task-embedding search and fine-tuning."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cortexmt.agents import TaskInfo
from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
from cortexmt.policies.imitation.policy_files import save_policy


def test_embedding_search_changes_no_weight_and_fits_the_demos(data, small_encoder):
    from cortexmt.policies.adapters.adaptation import SearchConfig, search_embedding
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig

    torch.manual_seed(0)
    policy = AdaptersPolicy(AdaptersConfig(encoder="small-test", embedding_dim=8), small_encoder)
    data.actions[:] = 0.7  # a behaviour the embedding alone can express
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    seen = []
    embedding, losses = search_embedding(
        policy, data, SearchConfig(steps=150, chunk=4), after_step=lambda n, e: seen.append((n, e))
    )
    for key, value in policy.state_dict().items():
        assert torch.equal(value, before[key]), key
    assert embedding.shape == (8,) and embedding.abs().sum() > 0
    # the hook that tunes the number of steps sees every step's embedding, the last one returned
    assert [n for n, _ in seen] == list(range(1, 151)) and torch.equal(seen[-1][1], embedding)
    assert not torch.equal(seen[0][1], embedding)
    assert np.mean(losses[-5:]) < 0.75 * np.mean(losses[:5])


def test_finetuning_keeps_its_weights_to_the_adapted_task(data, small_encoder, tmp_path):
    """``--adapt finetune``: the unseen task gets its own trained copy (the loss falls); the
    agent's weights, and so its actions on known tasks, are exactly as before."""
    from cortexmt.policies.adapters.adaptation import FinetuneConfig, finetune
    from cortexmt.policies.adapters.agent import WEIGHTS_PREFIX, AdaptersAgent
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig

    torch.manual_seed(0)
    policy = AdaptersPolicy(AdaptersConfig(encoder="small-test", embedding_dim=8), small_encoder)
    data.actions[:] = 0.7
    path = save_policy(tmp_path / "p.safetensors", policy.eval())
    _, _, losses = finetune(policy, data, FinetuneConfig(steps=60, lr=1e-3))
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])

    agent = AdaptersAgent(str(path), finetune_steps=40)
    before = {k: v.clone() for k, v in agent.policy.state_dict().items()}
    observation = {
        "pixels": np.random.default_rng(1).integers(0, 256, (1, 3, 32, 32, 3), dtype=np.uint8),
        "proprio": np.zeros((1, 30), np.float32),
    }
    known, unseen = TaskInfo.of("metaworld-hammer"), TaskInfo.of("metaworld-door-open")
    agent.reset(known, [0])
    known_actions = agent.act(observation)
    state = agent.adapt(unseen, data, "finetune")
    assert any(k.startswith(WEIGHTS_PREFIX + "middle.") for k in state)
    assert not any(k.startswith(WEIGHTS_PREFIX + "encoder.") for k in state)
    for key, value in agent.policy.state_dict().items():
        assert torch.equal(value, before[key]), key
    with pytest.raises(ValueError, match="unseen task"):  # adapting alone changes nothing
        agent.reset(unseen, [0])
    agent.set_adaptation(unseen, state)
    agent.reset(unseen, [0])
    tuned = agent.policy.state_dict()
    assert any(not torch.equal(tuned[k], before[k]) for k in before if k.startswith("middle."))
    assert not np.allclose(agent.act(observation), known_actions)
    agent.reset(known, [0])
    np.testing.assert_array_equal(agent.act(observation), known_actions)
    with pytest.raises(ValueError, match="adapts by"):
        agent.adapt(unseen, data, "prompt-tuning")
