"""cortexmt-viz: attention maps, attention mass on object masks, the task-embedding space,
rollouts and per-task bars, each on a tiny checkpoint built here (no shipped weight, no
dataset)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch

from cortexmt.catalogue import CATALOGUE, ObservationConfig
from cortexmt.cli.viz import main
from cortexmt.policies.adapters.attention import block_attention, last_block_attention, patch_mass
from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig
from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
from cortexmt.policies.imitation.policy_files import save_policy
from cortexmt.viz import VizError
from cortexmt.viz import measures as m

ROOT = Path(__file__).parents[1]
PNG = b"\x89PNG\r\n\x1a\n"


def tiny_policy(encoder, seed=0, **config) -> AdaptersPolicy:
    """An adapters policy on the 2-block test encoder; middle adapters drawn at random (not
    the identity) unless ``zero_init_middle`` says otherwise."""
    torch.manual_seed(seed)
    config = {"encoder": "small-test", "embedding_dim": 8, "zero_init_middle": False, **config}
    return AdaptersPolicy(AdaptersConfig(**config), encoder).eval()


def is_png(path: Path) -> bool:
    return path.is_file() and path.stat().st_size > 1000 and path.read_bytes()[:8] == PNG


# --- attention ---------------------------------------------------------------------------


def test_recomputed_attention_gives_back_the_blocks_output(small_encoder):
    block = small_encoder.blocks[-1]
    tokens = torch.randn(3, 5, small_encoder.width)
    weights, values = block_attention(block, tokens)
    assert weights.shape == (3, 2, 5, 5)
    torch.testing.assert_close(weights.sum(-1), torch.ones(3, 2, 5))
    mixed = (weights @ values).transpose(1, 2).reshape(3, 5, -1)
    attended = tokens + block.ls1(block.attn.proj(block.attn.norm(mixed)))
    rebuilt = attended + block.ls2(block.mlp(block.norm2(attended)))
    with torch.no_grad():
        torch.testing.assert_close(rebuilt, block(tokens), atol=1e-5, rtol=1e-5)


def test_last_block_attention_is_taken_after_the_middle_adapters(small_encoder):
    policy = tiny_policy(small_encoder)
    images = torch.randn(2, 3, 32, 32)
    e = policy.task_embedding.weight[[0, 5]].detach()
    with torch.no_grad():
        entering = policy.middle[0](small_encoder.blocks[0](small_encoder.embed(images)), e)
        expected, _ = block_attention(small_encoder.blocks[1], entering)
    weights = last_block_attention(policy, images, e)
    torch.testing.assert_close(weights, expected)
    other = last_block_attention(policy, images, policy.task_embedding.weight[[3, 3]].detach())
    assert not torch.allclose(weights, other)  # the task reaches the last block's attention
    mass = patch_mass(policy, weights)
    assert mass.shape == (2, 2, 2)  # 32 px in 16 px patches
    heads, tokens = weights.shape[1], weights.shape[2]
    cls_share = weights.sum(dim=(1, 2))[:, 0].numpy()
    np.testing.assert_allclose(mass.sum(axis=(1, 2)) + cls_share, heads * tokens, rtol=1e-5)


def test_normalised_maps_and_mass_on_masks():
    grid = np.array([[1.0, 3.0], [5.0, 9.0]])
    normed = m.normalise(grid)
    assert normed.min() == 0.0 and normed.max() == 1.0
    np.testing.assert_allclose(normed, [[0.0, 0.25], [0.5, 1.0]])
    assert not m.normalise(np.full((2, 2), 4.0)).any()
    mask = np.zeros((32, 32), bool)
    mask[:16, :16] = True  # the top-left patch
    mask[16:24, 16:] = True  # half of the bottom-right patch
    np.testing.assert_allclose(m.patch_coverage(mask, 2), [[1.0, 0.0], [0.0, 0.5]])
    assert m.mass_share(np.ones((2, 2)), mask) == pytest.approx(m.area_share(mask))
    assert m.mass_share(np.array([[2.0, 0.0], [0.0, 0.0]]), mask) == 1.0
    assert m.mass_share(np.array([[0.0, 0.0], [0.0, 4.0]]), mask) == 0.5
    with pytest.raises(VizError, match="does not split"):
        m.patch_coverage(np.zeros((30, 30), bool), 4)
    assert m.mean_and_error([[1.0, 3.0], [5.0, 7.0]]) == (4.0, pytest.approx(2.0))
    assert m.mean_and_error([[1.0, 2.0]]) == (1.5, None)  # one episode: no error


def test_object_masks_cover_exactly_the_pixels_of_the_task_objects():
    """Hiding the masked objects changes those pixels and no other (shadows and reflections
    are off), and the env's own frame is the renderer's: the mask is pixel-aligned."""
    import gymnasium as gym

    from cortexmt.rendering import FrameRenderer
    from cortexmt.viz.frames import object_mask, task_objects

    spec = CATALOGUE.get("metaworld-assembly")
    env = gym.make(spec.env_id, image_size=64, pixels=False, render_mode="rgb_array")
    try:
        env.reset(seed=400)
        backend = env.unwrapped
        model, data = backend._mujoco()
        segmentation = backend.segmentation()
        assert segmentation.shape == (64, 64, 2)
        mask = object_mask(model, segmentation, task_objects(spec.name))
        renderer = FrameRenderer(model, spec.camera, spec.render, ObservationConfig(64))
        frame = renderer.render(data)
        np.testing.assert_array_equal(frame, env.render())
        np.testing.assert_array_equal(renderer.segment(data), segmentation)
        bodies = [model.body(n).id for n in ("RoundNut", "asmbly_peg", "peg")]
        model.geom_rgba[np.isin(model.geom_bodyid, bodies), 3] = 0.0
        changed = np.any(renderer.render(data) != frame, axis=-1)
        renderer.close()
    finally:
        env.close()
    assert 20 < mask.sum() < mask.size / 4
    assert not (changed & ~mask).any()
    assert changed[mask].mean() > 0.9


def test_held_out_frames_come_from_validation_seeds():
    from cortexmt.envs.experts import make_expert
    from cortexmt.viz.frames import held_out_frames, task_objects

    frames = held_out_frames("adroit-relocate", 1, (0, 15), ObservationConfig(32), make_expert)
    assert [(f.seed, f.step) for f in frames] == [(400, 0), (400, 15)]
    for held in frames:
        assert held.frame.shape == (32, 32, 3) and held.mask.shape == (32, 32)
        assert held.mask.any()
    with pytest.raises(VizError, match="no task objects are defined for dmc-walker-walk"):
        task_objects("dmc-walker-walk")
    with pytest.raises(VizError, match="steps must be in 0..200"):
        held_out_frames("adroit-relocate", 1, (201,), ObservationConfig(32), make_expert)


def test_default_steps_cover_the_expert_until_it_succeeds():
    from cortexmt.viz.frames import active_end, default_steps

    success = np.zeros(501, bool)
    assert active_end({"success": success}) == 500  # never solved: the whole episode
    success[120:] = True
    assert active_end({"success": success}) == 120
    assert default_steps(120) == (15, 45, 75, 105)
    assert default_steps(2) == (0, 1, 2)  # fewer distinct steps than asked for


def test_attention_command_on_tiny_checkpoints(small_encoder, tmp_path, capsys):
    plain = save_policy(tmp_path / "b.safetensors", tiny_policy(small_encoder, middle="none"))
    adapted = save_policy(tmp_path / "f.safetensors", tiny_policy(small_encoder, seed=1))
    out = tmp_path / "attention"
    argv = ["attention", "--checkpoints", str(plain), str(adapted), "--labels", "(b)", "(f)"]
    argv += ["--tasks", "adroit-relocate", "--episodes", "2", "--steps", "0", "30", "--out"]
    assert main([*argv, str(out)]) == 0
    assert is_png(out / "adroit-relocate.png")
    report = json.loads((out / "attention-mass.json").read_text())
    assert report["command"].startswith("cortexmt-viz attention --checkpoints")
    assert (out / "command.txt").read_text() == report["command"] + "\n"
    task = report["tasks"]["adroit-relocate"]
    assert task["seeds"] == [400, 401] and 0 < task["area_share"] < 1
    for label in ("(b)", "(f)"):
        model = task["models"][label]
        assert len(model["per_frame"]) == 4
        assert all(0.0 <= v <= 1.0 for v in model["per_frame"])
        assert model["mass_share"] == pytest.approx(np.mean(model["per_frame"]))
    assert task["models"]["(b)"]["minus_first"] is None
    assert task["frames"] == [[400, 0], [400, 30], [401, 0], [401, 30]]
    assert task["models"]["(b)"]["adapter_shift"] == 0.0  # no middle adapters
    assert task["models"]["(f)"]["adapter_shift"] > 0.0
    assert "| adroit-relocate | (f) |" in (out / "attention-mass.md").read_text()
    assert "(f)" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--checkpoints", "missing.safetensors"], "no adapters checkpoint at missing.safetensors"),
        (["--tasks", "dmc-walker-walk"], "no task objects are defined for dmc-walker-walk"),
        (["--tasks", "metaworld-door-open"], "unseen task: attention needs a learned embedding"),
    ],
)
def test_attention_refuses_bad_input_in_one_line(small_encoder, tmp_path, capsys, argv, message):
    path = save_policy(tmp_path / "p.safetensors", tiny_policy(small_encoder))
    base = ["attention", "--checkpoints", str(path), "--out", str(tmp_path / "out")]
    assert main(base + argv) == 1
    error = capsys.readouterr().err
    assert message in error and error.count("\n") == 1


# --- the task-embedding space ------------------------------------------------------------


def test_pca_and_nearest_known_task_on_constructed_points():
    rng = np.random.default_rng(0)
    basis, _ = np.linalg.qr(rng.normal(size=(8, 2)))  # two orthonormal directions in 8-D
    plane = rng.normal(size=(10, 2)) * [3.0, 1.0]
    points = plane @ basis.T + 5.0
    coords, explained = m.pca_2d(points)
    assert explained.sum() == pytest.approx(1.0)
    assert explained[0] > explained[1]
    distances = np.linalg.norm(points[:, None] - points[None], axis=-1)
    np.testing.assert_allclose(np.linalg.norm(coords[:, None] - coords[None], axis=-1), distances)
    references = rng.normal(size=(4, 8))
    queries = 2.0 * references[[2, 0, 3]] + 0.01 * rng.normal(size=(3, 8))
    index, cosine = m.nearest(queries, references)
    assert index.tolist() == [2, 0, 3] and np.all(cosine > 0.99)
    np.testing.assert_allclose(np.diag(m.cosine_similarity(references)), 1.0)


def fewshot_file(tmp_path: Path, learned: np.ndarray, sha256: str, method="te-search") -> Path:
    """A te-search results file whose unseen task i searched ``3 x`` known row ``i % 12``."""
    from test_leaderboard import few_shot_results

    data = few_shot_results(5, method=method, solved=2)
    data["checkpoint"] = {"path": "p.safetensors", "sha256": sha256}
    for i, record in enumerate(data["adaptation"]["tasks"].values()):
        record["state"] = {"embedding": (3.0 * learned[i % 12]).tolist()}
    path = tmp_path / f"{method}.json"
    path.write_text(json.dumps(data))
    return path


def test_embeddings_command_finds_each_unseen_tasks_nearest_known_task(small_encoder, tmp_path):
    from cortexmt.policies.encoders.checkpoints import file_sha256

    policy = tiny_policy(small_encoder)
    path = save_policy(tmp_path / "p.safetensors", policy)
    learned = policy.task_embedding.weight.detach().numpy()
    results = fewshot_file(tmp_path, learned, file_sha256(path))
    out = tmp_path / "embeddings"
    argv = ["embeddings", "--checkpoint", str(path), "--results", str(results), "--out", str(out)]
    assert main(argv) == 0
    for name in ("embeddings-pca.png", "embeddings-cosine.png"):
        assert is_png(out / name)
    record = json.loads((out / "embeddings.json").read_text())
    known = [s.name for s in CATALOGUE.select("known")]
    unseen = [s.name for s in CATALOGUE.select("unknown")]
    assert [r["task"] for r in record["nearest_known"]] == unseen
    assert [r["nearest_known"] for r in record["nearest_known"]] == [
        known[i % 12] for i in range(15)
    ]
    assert all(r["cosine"] == pytest.approx(1.0) for r in record["nearest_known"])
    assert len(record["points"]) == 12 + 15
    table = (out / "nearest-known-task.md").read_text()
    assert f"| {unseen[0]} | {known[0]} | 1.000 |" in table


def test_embeddings_refuse_files_that_hold_no_searched_embeddings(small_encoder, tmp_path, capsys):
    from test_leaderboard import results

    path = save_policy(tmp_path / "p.safetensors", tiny_policy(small_encoder))
    learned = np.ones((12, 8))
    known_run = tmp_path / "known.json"
    known_run.write_text(json.dumps(results()))
    cases = {
        known_run: "not a few-shot run",
        fewshot_file(tmp_path, learned, "0" * 64, "finetune"): "a 'finetune' few-shot run",
        fewshot_file(tmp_path, learned, "0" * 64): "searched through checkpoint 000000000000",
    }
    for results_file, message in cases.items():
        argv = ["embeddings", "--checkpoint", str(path), "--results", str(results_file)]
        assert main([*argv, "--out", str(tmp_path / "out")]) == 1
        assert message in capsys.readouterr().err


# --- rollouts ----------------------------------------------------------------------------


def test_rollouts_stop_once_a_success_and_a_failure_are_found(tmp_path):
    from cortexmt.viz.rollouts import candidates, find_rollouts

    specs = CATALOGUE.select("dmc", "known")[:2]
    assert candidates(specs, "val", 3) == [
        (specs[0].name, 400),
        (specs[1].name, 400),
        (specs[0].name, 401),
    ]
    scores = {(specs[0].name, 400): 10.0, (specs[1].name, 400): 20.0, (specs[0].name, 401): 80.0}
    played = []

    def play(agent, checkpoint, task, seeds, observation, video, options):
        played.append((task, seeds[0]))
        Path(video).write_bytes(b"mp4")
        return [{"score": scores[(task, seeds[0])]}]

    found = find_rollouts(
        "a", None, specs, "val", 6, ObservationConfig(32), tmp_path, 50.0, play=play, progress=False
    )
    assert played == list(scores)  # stopped at the first success
    assert found.found["failure"]["seed"] == 400 and found.found["success"]["seed"] == 401
    assert (tmp_path / "dmc-success.mp4").read_bytes() == b"mp4"
    assert "3 episodes played" in found.summary()


def test_rollouts_command_writes_videos_and_a_contact_sheet(small_encoder, tmp_path, capsys):
    from cortexmt.viz.rollouts import count_frames

    path = save_policy(tmp_path / "p.safetensors", tiny_policy(small_encoder))
    out = tmp_path / "rollouts"
    argv = ["rollouts", "--checkpoint", str(path), "--tasks", "adroit-pen", "--episodes", "2"]
    assert main([*argv, "--image-size", "32", "--sheet-frames", "4", "--out", str(out)]) == 0
    record = json.loads((out / "rollouts.json").read_text())
    adroit = record["benchmarks"]["adroit"]
    assert [(p["seed"], p["outcome"]) for p in adroit["played"]] == [
        (400, "failure"),
        (401, "failure"),
    ]
    assert set(adroit["found"]) == {"failure"}  # an untrained policy never succeeds
    assert count_frames(out / "adroit-failure.mp4") == 101  # the reset frame + 100 steps
    assert not (out / "adroit-success.mp4").exists()
    assert is_png(out / "contact-sheet.png")
    assert "no success" in (out / "rollouts.md").read_text()
    assert "adroit: 2 episodes played" in capsys.readouterr().out


# --- bars --------------------------------------------------------------------------------


def test_bars_command_draws_any_results_files(tmp_path, capsys):
    from test_leaderboard import few_shot_results, results

    files = []
    for name, data in [("a", results()), ("b", results()), ("c", few_shot_results(5))]:
        files.append(tmp_path / f"{name}.json")
        files[-1].write_text(json.dumps(data))
    out = tmp_path / "bars"
    assert main(["bars", *map(str, files), "--out", str(out)]) == 0
    assert is_png(out / "per-task.png")
    assert (out / "command.txt").read_text().startswith("cortexmt-viz bars")
    broken = tmp_path / "broken.json"
    broken.write_text("{}")
    assert main(["bars", str(broken), "--out", str(out)]) == 1
    assert "broken.json" in capsys.readouterr().err


def test_the_command_is_installed_with_its_package():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert project["project"]["scripts"]["cortexmt-viz"] == "cortexmt.cli.viz:main"
    assert "cortexmt.viz" in project["tool"]["setuptools"]["packages"]
