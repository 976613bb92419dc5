import dataclasses
import subprocess
import sys

import gymnasium as gym
import pytest

import cortexmt
from cortexmt.catalogue import CATALOGUE, Camera, Catalogue, Metric, TaskSpec


def test_counts_are_derived_from_tags():
    assert len(CATALOGUE) == 27
    assert len(CATALOGUE.select("known")) == 12
    assert len(CATALOGUE.select("unknown")) == 15
    assert [len(CATALOGUE.select(b)) for b in ("adroit", "dmc", "metaworld")] == [2, 5, 20]
    assert len(CATALOGUE.select("metaworld", "known")) == 5
    assert all(spec.benchmark == "metaworld" for spec in CATALOGUE.select("unknown"))


def test_known_tasks_have_stable_indices():
    known = [spec.name for spec in CATALOGUE.select("known")]
    assert [CATALOGUE.index(name) for name in known] == list(range(12))
    with pytest.raises(ValueError, match="not among"):
        CATALOGUE.index("metaworld-door-open")


def test_paper_task_list():
    names = {spec.name for spec in CATALOGUE}
    assert "dmc-reacher-easy" in names and "dmc-reacher-hard" not in names
    assert {"metaworld-assembly", "metaworld-push-back", "adroit-relocate"} <= names


def test_duplicate_names_are_rejected():
    catalogue = Catalogue()
    spec = CATALOGUE.get("dmc-walker-walk")
    catalogue.add(spec)
    with pytest.raises(ValueError, match="already in the catalogue"):
        catalogue.add(dataclasses.replace(spec, horizon=10))


def test_unknown_tag_and_task_errors_name_the_alternatives():
    with pytest.raises(ValueError, match="tags in use"):
        CATALOGUE.select("mujoco")
    with pytest.raises(KeyError, match="metaworld-assembly"):
        CATALOGUE.get("metaworld-assembli")
    assert CATALOGUE.get("CortexMT/dmc-walker-walk-v0").name == "dmc-walker-walk"


@pytest.mark.parametrize(
    "change, message",
    [
        ({"benchmark": "atari"}, "benchmark must be one of"),
        ({"setting": "train"}, "setting must be one of"),
        ({"action_dim": 31}, "action_dim must be in"),
        ({"proprio_dim": -1}, "proprio_dim must be in"),
        ({"name": "walker-walk"}, "must start with 'dmc-'"),
    ],
)
def test_spec_validation(change, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(CATALOGUE.get("dmc-walker-walk"), **change)


def test_camera_and_metric_validation():
    with pytest.raises(ValueError, match="exactly one"):
        Camera(name="a", index=0)
    with pytest.raises(ValueError, match="exactly one"):
        Camera(position=(0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="min_success_steps"):
        Metric("success_steps")
    with pytest.raises(ValueError, match="return_divisor"):
        Metric("last_step_success", return_divisor=10.0)


def test_action_mask_marks_the_native_components():
    spec = CATALOGUE.get("metaworld-hammer")
    assert spec.action_mask == (True,) * 4 + (False,) * 26
    assert all(CATALOGUE.get("adroit-relocate").action_mask)


def test_every_task_is_registered_with_its_horizon():
    for spec in CATALOGUE:
        registered = gym.spec(spec.env_id)
        assert registered.max_episode_steps == spec.horizon
        assert registered.namespace == "CortexMT"
    assert gym.spec("CortexMT/adroit-pen-v0").max_episode_steps == 100
    cortexmt.register_all()  # idempotent


def test_unknown_id_gets_gymnasiums_suggestion():
    with pytest.raises(gym.error.NameNotFound, match="Did you mean: `metaworld-assembly`"):
        gym.make("CortexMT/metaworld-assembli-v0")


def test_import_loads_no_simulator():
    code = (
        "import sys, cortexmt, gymnasium as gym; gym.spec('CortexMT/dmc-walker-walk-v0');"
        "print(sorted(m for m in ('mujoco', 'metaworld', 'dm_control', 'gymnasium_robotics',"
        " 'torch') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_making_a_dmc_task_does_not_import_metaworld():
    code = (
        "import sys, cortexmt, gymnasium as gym; gym.make('CortexMT/dmc-reacher-easy-v0', "
        "image_size=16).reset(seed=0); print('metaworld' in sys.modules, "
        "'gymnasium_robotics' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False False"


def test_task_spec_is_frozen():
    spec: TaskSpec = CATALOGUE.get("adroit-pen")
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.horizon = 5
