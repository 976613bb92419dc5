"""The adapters agent in the harness: frame reuse, unseen tasks, test-time ablations, few-shot."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from frozen_agents import fake_episode

from cortexmt.agents import TaskInfo
from cortexmt.catalogue import ObservationConfig
from cortexmt.policies import encoders
from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
from cortexmt.policies.imitation.policy_files import save_policy


def test_agent_reuses_frames_and_matches_a_full_encode(data, small_encoder, tmp_path, monkeypatch):
    from cortexmt.policies.adapters.agent import AdaptersAgent
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig

    torch.manual_seed(0)
    policy = AdaptersPolicy(AdaptersConfig(encoder="small-test", embedding_dim=8), small_encoder)
    path = save_policy(tmp_path / "p.safetensors", policy.eval())
    agent = AdaptersAgent(str(path))
    calls = []
    original = agent._represent
    monkeypatch.setattr(agent, "_represent", lambda f: calls.append(len(f)) or original(f))
    agent.reset(TaskInfo.of("metaworld-hammer"), [0, 1])
    frames = np.random.default_rng(0).integers(0, 256, (6, 2, 32, 32, 3), dtype=np.uint8)
    proprio = np.zeros((2, 30), np.float32)
    for step in range(4):
        history = [frames[max(step + k - 2, 0)] for k in range(3)]
        pixels = np.stack(history, axis=1)
        actions = agent.act({"pixels": pixels, "proprio": proprio})
        with torch.no_grad():
            e = policy.task_embedding(torch.full((2,), 11))
            expected = policy(torch.from_numpy(pixels), torch.from_numpy(proprio), e)
        np.testing.assert_allclose(actions, expected.clamp(-1, 1).numpy(), atol=1e-5)
    assert calls == [2, 2, 2, 2, 2, 2]  # three frames at reset, then only the newest


def test_unseen_tasks_need_an_adapted_embedding(small_encoder, tmp_path):
    from cortexmt.policies.adapters.agent import AdaptersAgent
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig

    policy = AdaptersPolicy(AdaptersConfig(encoder="small-test", embedding_dim=8), small_encoder)
    agent = AdaptersAgent(str(save_policy(tmp_path / "p.safetensors", policy)))
    with pytest.raises(ValueError, match="unseen task"):
        agent.reset(TaskInfo.of("metaworld-door-open"), [0])


def test_test_time_ablations_draw_reproducible_embeddings(small_encoder, tmp_path):
    from cortexmt.policies.adapters.agent import AdaptersAgent
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig

    policy = AdaptersPolicy(AdaptersConfig(encoder="small-test", embedding_dim=8), small_encoder)
    path = str(save_policy(tmp_path / "p.safetensors", policy))
    table = policy.task_embedding.weight.detach()
    hammer = TaskInfo.of("metaworld-hammer")
    picked = AdaptersAgent(path, task_embedding="random-learned")
    picked.reset(hammer, [500, 501, 502, 503])
    assert all(any(torch.equal(row, t) for t in table) for row in picked._embedding)
    rows = {tuple(row.tolist()) for row in picked._embedding}
    assert len(rows) > 1  # a different pick per episode
    random = AdaptersAgent(path, task_embedding="random")
    random.reset(hammer, [500, 501])
    first = random._embedding.clone()
    random.reset(hammer, [500, 501])
    assert torch.equal(first, random._embedding)
    assert not any(torch.allclose(row, t) for row in first for t in table)
    with pytest.raises(ValueError, match="task_embedding must be one of"):
        AdaptersAgent(path, task_embedding="zeros")


def test_harness_passes_agent_options_and_rejects_unknown_ones(tmp_path):
    from cortexmt.agents import load_agent
    from cortexmt.evaluation import EvalConfig

    with pytest.raises(ValueError, match="agent 'random' takes no option 'task_embedding'"):
        load_agent("random", task_embedding="random")
    config = EvalConfig(
        agent="random",
        tasks=("dmc-reacher-easy",),
        split="val",
        episodes=1,
        agent_options=(("task_embedding", "random"),),
    )
    assert config.fingerprint()["agent_options"] == {"task_embedding": "random"}
    assert "agent_options" not in EvalConfig(agent="random", tasks=("adroit-pen",)).fingerprint()


def test_fewshot_evaluation_adapts_once_and_records_the_embedding(
    small_encoder, tmp_path, monkeypatch
):
    """The harness adapts to an unseen task from its demos, saves it, and resumes with it."""
    import cortexmt.datasets as datasets
    from cortexmt import fewshot
    from cortexmt.evaluation import EvalConfig, adaptation_fingerprint, evaluate
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig

    task = "metaworld-door-open"
    demos = [fake_episode(j, 12) for j in range(3)]
    monkeypatch.setattr(datasets, "load_episodes", lambda name, size=96, home=None: demos)
    policy = AdaptersPolicy(AdaptersConfig(encoder="small-test", embedding_dim=8), small_encoder)
    path = save_policy(tmp_path / "p.safetensors", policy.eval())
    adapted = []
    from cortexmt.policies.adapters.agent import AdaptersAgent

    original = AdaptersAgent.adapt
    monkeypatch.setattr(
        AdaptersAgent, "adapt", lambda self, *a: adapted.append(a[0].name) or original(self, *a)
    )
    config = EvalConfig(
        agent="adapters",
        tasks=(task,),
        split="test",
        episodes=1,
        checkpoint=str(path),
        observation=ObservationConfig(32),
        fewshot_demos=2,
        agent_options=(("search_steps", "3"),),
    )
    out = tmp_path / "few.json"
    made_by = adaptation_fingerprint(config.fingerprint())
    agent = AdaptersAgent(str(path), search_steps=3)
    first = fewshot.prepare(agent, [task], 2, "te-search", out, made_by)
    assert first[task]["demo_seeds"] == [0, 1] and len(first[task]["state"]["embedding"]) == 8
    results = evaluate(config, out, progress=False)
    assert adapted == [task]  # prepared once; the run reused the saved adaptation
    assert results["adaptation"]["tasks"][task]["state"] == first[task]["state"]
    assert results["adaptation"]["demos"] == 2
    with pytest.raises(ValueError, match="known task"):
        fewshot.prepare(agent, ["metaworld-hammer"], 2, "te-search", tmp_path / "k.json", made_by)
    # The results deleted and the run started again on other weights: the saved embedding
    # was adapted for the first weights, and is refused rather than played with these.
    out.unlink()
    torch.manual_seed(1)
    other = AdaptersPolicy(AdaptersConfig(encoder="small-test", embedding_dim=8), small_encoder)
    config = dataclasses.replace(
        config, checkpoint=str(save_policy(tmp_path / "q.safetensors", other))
    )
    with pytest.raises(fewshot.AdaptationError, match="another run's adaptations .*checkpoint"):
        evaluate(config, out, progress=False)
    assert adapted == [task] and not out.exists()


def test_a_folder_of_adaptations_is_reused_only_by_the_run_that_made_it(tmp_path):
    """Its ``made-by.json`` is written before its first file; a folder of files without one
    (from before it was recorded) is refused too, never trusted."""
    from cortexmt import fewshot

    folder = tmp_path / "few.json.adapted"
    run = {"commit": "abc", "threads": 1, "fewshot": {"demos": 5, "adapt": "te-search"}}
    fewshot.claim_folder(folder, run)
    fewshot.claim_folder(folder, run)  # the same run, resumed
    with pytest.raises(fewshot.AdaptationError, match="threads 1 in made-by.json, 2 now"):
        fewshot.claim_folder(folder, {**run, "threads": 2})
    (folder / fewshot.MADE_BY).write_text("{")
    with pytest.raises(fewshot.AdaptationError, match="not JSON"):
        fewshot.claim_folder(folder, run)
    (folder / fewshot.MADE_BY).unlink()
    (folder / ".x.tmp.safetensors").write_bytes(b"")  # a temporary a kill left
    fewshot.claim_folder(folder, run)
    (folder / fewshot.MADE_BY).unlink()
    (folder / "metaworld-door-open.safetensors").write_bytes(b"")
    with pytest.raises(fewshot.AdaptationError, match="1 saved adaptations and no made-by"):
        fewshot.claim_folder(folder, run)


def test_fewshot_adaptation_computes_at_the_runs_threads(small_encoder, tmp_path, monkeypatch):
    """``--threads`` holds for the adaptation as for the episodes: the adapted embedding,
    like the episodes, depends on the thread count, so a run at 1 thread adapts at 1."""
    import torch

    from cortexmt import fewshot
    from cortexmt.evaluation import EvalConfig, evaluate

    seen = []

    def prepare(agent, tasks, *args):
        seen.append(torch.get_num_threads())
        return {}

    monkeypatch.setattr(fewshot, "prepare", prepare)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        config = EvalConfig(
            agent="random", tasks=("metaworld-door-open",), episodes=1, fewshot_demos=2, threads=1
        )
        evaluate(config, tmp_path / "few.json", progress=False)
        assert seen == [1] and torch.get_num_threads() == 2  # and back after the run
    finally:
        torch.set_num_threads(before)


@pytest.mark.slow
@pytest.mark.parametrize("agent", ["adapters", "single-task-cls"])
def test_frozen_encoder_agents_run_in_the_harness(agent, tmp_path):
    """Checkpoints on the (randomly initialised) cpu-scale encoder, scored end to end."""
    from cortexmt.evaluation import EvalConfig, evaluate
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig
    from cortexmt.policies.single_task.training_single_task import build_single_task

    encoder = encoders.make_encoder("mae-tiny-cortexmt", pretrained=False)
    task = "adroit-pen"  # 100 steps: the shortest episodes
    if agent == "adapters":
        model = AdaptersPolicy(AdaptersConfig(embedding_dim=8), encoder)
    else:
        model = build_single_task([task], encoder)
    path = save_policy(tmp_path / "agent.safetensors", model.eval())
    config = EvalConfig(
        agent=agent, tasks=(task,), split="val", episodes=2, batch_size=2, checkpoint=str(path)
    )
    results = evaluate(config, tmp_path / "r.json", progress=False)
    assert len(results["tasks"][task]["episodes"]) == 2
    assert results["config"]["checkpoint"] == str(path)
    again = evaluate(config, tmp_path / "again.json", progress=False)
    assert again["tasks"][task]["episodes"] == results["tasks"][task]["episodes"]
    # One batch per worker process: at one thread count, the episodes do not depend on where
    # a batch runs (at the default, 1 worker has 2 threads and 2 workers 1 each, and a torch
    # agent's float sums, hence its returns, differ in their last digits).
    one = dataclasses.replace(config, batch_size=1, threads=1)
    alone = evaluate(one, tmp_path / "one.json", progress=False)
    assert alone["hardware"]["threads_per_worker"] == 1
    two = dataclasses.replace(one, workers=2)
    spread = evaluate(two, tmp_path / "two.json", progress=False)
    assert spread["tasks"][task]["episodes"] == alone["tasks"][task]["episodes"]


@pytest.mark.parametrize(
    "agent, card",
    [("adapters", "adapters-cpu.json"), ("single-task-cls", "single-task-cls-cpu.json")],
)
def test_an_agent_reports_how_its_checkpoint_was_trained(agent, card):
    """Results files carry the training run's configuration (seed included), so runs of one
    recipe on several training seeds can be grouped."""
    import json

    from cortexmt.agents import load_agent
    from cortexmt.policies.encoders import WEIGHTS_DIR

    training = load_agent(agent).config()["training"]
    model_card = json.loads((WEIGHTS_DIR / card).read_text())
    assert training["train"] == model_card["train"]
    assert training["commit"] == model_card["trained_at_commit"]


@pytest.mark.skipif(
    not torch.cuda.is_available(), reason="needs a CUDA GPU (torch.cuda.is_available() is False)"
)
def test_the_agent_on_cuda_acts_as_on_the_cpu_and_adapts_on_the_cpu(data, small_encoder, tmp_path):
    from cortexmt.policies.adapters.agent import AdaptersAgent
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig

    torch.manual_seed(0)
    policy = AdaptersPolicy(AdaptersConfig(encoder="small-test", embedding_dim=8), small_encoder)
    path = str(save_policy(tmp_path / "p.safetensors", policy.eval()))
    frames = np.random.default_rng(0).integers(0, 256, (2, 3, 32, 32, 3), dtype=np.uint8)
    observations = {"pixels": frames, "proprio": np.zeros((2, 30), np.float32)}
    actions = {}
    for device in ("cpu", "cuda"):
        agent = AdaptersAgent(path, task_embedding="random", search_steps=2, device=device)
        agent.reset(TaskInfo.of("metaworld-hammer"), [500, 501])
        actions[device] = agent.act(observations)
    np.testing.assert_allclose(actions["cuda"], actions["cpu"], atol=1e-4)
    state = agent.adapt(TaskInfo.of("metaworld-door-open"), data, "te-search")
    assert next(agent.policy.parameters()).device.type == "cuda"  # back where it plays
    agent.set_adaptation(TaskInfo.of("metaworld-door-open"), state)
    agent.reset(TaskInfo.of("metaworld-door-open"), [500, 501])
    assert agent.act(observations).shape == (2, 30)
