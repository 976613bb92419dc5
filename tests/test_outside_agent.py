"""An agent of a user's own, in a folder of its own and installed nowhere (issue 40): named by
import path (``--agent my_agent:ZeroAgent --agent-path DIR``), evaluated here, in worker
processes and on Ray actors, recorded so that it can be replayed, validated for the
leaderboard whether or not its module is importable there; and ``--out`` that keeps an
earlier run's results file unless told to replace it."""

import importlib
import json
import re
import shutil
import sys
from pathlib import Path

import jsonschema
import pytest

from cortexmt.catalogue import CATALOGUE
from cortexmt.cli.eval import main as eval_main
from cortexmt.metrics import aggregates

#: The folder of the test agent (``my_agent.py``): on no ``sys.path`` of its own.
AGENT_DIR = Path(__file__).parent / "data" / "outside_agent"
AGENT = "my_agent:ZeroAgent"
#: The cheapest task to play (100 steps, no pixels rendered for this agent).
TASK = "adroit-pen"
BOARD_SCHEMA = Path(__file__).parents[1] / "leaderboard" / "schema.json"
SCHEMA = json.loads(BOARD_SCHEMA.read_text())


@pytest.fixture(autouse=True)
def fresh_search_path(monkeypatch):
    """Each test starts with no agent search path and no ``my_agent`` imported, and leaves
    none behind (both are process-wide, like ``sys.path``, which is restored too)."""
    monkeypatch.setattr(sys, "path", list(sys.path))
    monkeypatch.setenv("CORTEXMT_AGENT_PATH", "")
    sys.modules.pop("my_agent", None)
    yield
    sys.modules.pop("my_agent", None)


def _eval(capsys, out: Path, *arguments: str, agent: str = AGENT) -> tuple[int, list[str]]:
    """``cortexmt-eval`` in this process on one episode of :data:`TASK`: its exit code and
    its stderr lines other than the progress bar's."""
    command = ["--agent", agent, "--tasks", TASK, "--split", "val", "--episodes", "1"]
    code = eval_main([*command, "--out", str(out), *arguments])
    stderr = capsys.readouterr().err
    assert "Traceback" not in stderr
    return code, [line for line in stderr.splitlines() if not re.search(r"\d+/\d+ \[", line)]


def _agent_module():
    """``my_agent`` imported from its folder, as a user's script next to it would."""
    sys.path.insert(0, str(AGENT_DIR))
    importlib.invalidate_caches()
    return importlib.import_module("my_agent")


# --- cortexmt-eval --agent package.module:Class --agent-path DIR ----------------------------


def test_an_agent_in_a_folder_of_its_own_is_evaluated_by_import_path(tmp_path, capsys):
    out = tmp_path / "r.json"
    code, stderr = _eval(capsys, out, "--agent-path", str(AGENT_DIR))
    assert code == 0, stderr
    results = json.loads(out.read_text())
    assert results["agent"] == AGENT  # as verify will load it again
    assert results["command"].startswith(f"cortexmt-eval --agent {AGENT} ")
    assert results["command"].endswith(f" --agent-path {AGENT_DIR}")
    assert [e["seed"] for e in results["tasks"][TASK]["episodes"]] == [400]
    assert results["privileged"] is False and results["needs_pixels"] is False
    jsonschema.validate(results, SCHEMA)


@pytest.mark.parametrize(
    "agent, path, message",
    [
        (
            AGENT,
            False,
            r"agent 'my_agent:ZeroAgent': no module named 'my_agent' \(no --agent-path given\) "
            r"nor on sys.path \(.*site-packages.*\): give its folder with --agent-path DIR",
        ),
        ("my_agent:Nope", True, r"agent 'my_agent:Nope': module 'my_agent' \(.*my_agent.py\) "),
        ("my_agent:np", True, r"agent 'my_agent:np' is a module, not an Agent class"),
        ("my_agent:", True, r"agent 'my_agent:': an import path is package.module:ClassName"),
        (
            "antigravity:Agent",
            False,
            r"agent 'antigravity:Agent': 'antigravity' is a module of Python's standard library",
        ),
    ],
    ids=["no-module", "no-class", "not-an-agent", "malformed", "standard-library"],
)
def test_an_import_path_that_names_no_agent_is_one_line(tmp_path, capsys, agent, path, message):
    out = tmp_path / "r.json"
    where = ["--agent-path", str(AGENT_DIR)] if path else []
    code, stderr = _eval(capsys, out, *where, agent=agent)
    assert code == 1
    assert len(stderr) == 1 and re.match(f"cortexmt-eval: {message}", stderr[0]), stderr
    assert not out.exists() and not list(tmp_path.iterdir())  # refused before a journal
    assert "antigravity" not in sys.modules  # nothing of the standard library was imported


def test_a_missing_agent_path_folder_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as stopped:
        eval_main(["--agent", AGENT, "--agent-path", str(tmp_path / "nowhere")])
    assert stopped.value.code == 2
    assert f"--agent-path: agent search path {tmp_path / 'nowhere'}: no such folder" in (
        capsys.readouterr().err
    )


@pytest.mark.slow
def test_worker_processes_import_the_agent_from_its_folder(tmp_path, capsys):
    out = tmp_path / "r.json"
    arguments = ["--agent-path", str(AGENT_DIR), "--workers", "2", "--batch-size", "1"]
    code, stderr = _eval(capsys, out, *arguments, "--episodes", "2")
    assert code == 0, stderr
    results = json.loads(out.read_text())
    assert results["agent"] == AGENT and results["hardware"]["workers"] == 2
    assert [e["seed"] for e in results["tasks"][TASK]["episodes"]] == [400, 401]
    assert "my_agent" in sys.modules  # this process imported it too (its own copy, unplayed)


@pytest.mark.slow
def test_ray_actors_import_the_agent_from_its_folder(tmp_path, capsys):
    """A Ray instance started for the run: its actors do not share this process's
    ``sys.path``, only the environment it was started with."""
    pytest.importorskip("ray")
    out = tmp_path / "r.json"
    arguments = ["--agent-path", str(AGENT_DIR), "--backend", "ray", "--workers", "2"]
    code, stderr = _eval(capsys, out, *arguments, "--episodes", "2", "--batch-size", "1")
    assert code == 0, stderr
    results = json.loads(out.read_text())
    assert results["hardware"]["backend"] == "ray" and results["agent"] == AGENT
    assert [e["seed"] for e in results["tasks"][TASK]["episodes"]] == [400, 401]


def test_load_agent_takes_a_search_path_and_keeps_the_positional_call():
    from cortexmt.agents import is_import_path, load_agent, search_path

    agent = load_agent(AGENT, "weights.bin", search_path=[AGENT_DIR])
    assert type(agent).__name__ == "ZeroAgent" and agent.checkpoint == "weights.bin"
    assert search_path() == [AGENT_DIR.resolve()]  # what worker processes inherit
    assert type(load_agent("random")).__name__ == "RandomAgent"  # registered names as before
    assert is_import_path(AGENT) and not is_import_path("random")


# --- cortexmt.evaluate(obj): the class's import path ----------------------------------------


def test_an_agent_object_records_its_class_import_path(tmp_path):
    import cortexmt
    from cortexmt.evaluation import NotReplayable

    module = _agent_module()
    results = cortexmt.evaluate(module.ZeroAgent(), tasks=[TASK], split="val", episodes=1)
    assert results["agent"] == AGENT
    jsonschema.validate(results, SCHEMA)

    class Local(module.ZeroAgent):
        """Defined in a function: no other process can import it by name."""

    with pytest.warns(NotReplayable, match="record agent 'Local' and cannot be replayed"):
        local = cortexmt.evaluate(Local(), tasks=[TASK], split="val", episodes=1)
    assert local["agent"] == "Local"


# --- validate: an import-path agent, importable here or not ---------------------------------


def _submission(board: Path, folder: str, agent: str = AGENT, privileged: bool = False) -> Path:
    """A complete known-task submission of ``agent`` (one zero-scored episode per task) at
    ``board/submissions/<folder>/run.json``."""
    episode = {"seed": 500, "score": 0.0, "return": 0.0}
    episode.update(success_last=False, success_any=False)
    tasks = {
        spec.name: {"episodes": [episode], "mean": 0.0, "std": 0.0, "success_any": 0.0}
        for spec in CATALOGUE.select("known")
    }
    data = {
        "schema_version": 2,
        "agent": agent,
        "privileged": privileged,
        "needs_pixels": False,
        "config": {},
        "checkpoint": None,
        "commit": "0" * 40,
        "command": f"cortexmt-eval --agent {agent} --agent-path DIR --tasks known",
        "split": "test",
        "first_seed": 500,
        "episodes_per_task": 1,
        "image_size": 96,
        "render_size": 96,
        "tasks": tasks,
        "aggregates": aggregates({name: 0.0 for name in tasks}),
        "hardware": {},
        "wall_time_s": 1.0,
        "created": "2026-01-01T00:00:00+00:00",
    }
    path = board / "submissions" / folder / "run.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))
    shutil.copy(BOARD_SCHEMA, board / "schema.json")
    return path


def test_an_importable_agent_is_validated_against_its_class(tmp_path, monkeypatch):
    from cortexmt.leaderboard import (
        SubmissionError,
        agent_check_note,
        check_all_submissions,
        check_submission,
    )

    module = _agent_module()
    monkeypatch.setattr(module.ZeroAgent, "__init__", _never_constructed)
    path = _submission(tmp_path, "my_agent.ZeroAgent")
    (valid,) = check_all_submissions(tmp_path)
    assert valid.data["agent"] == AGENT and agent_check_note(valid.data) is None
    _submission(tmp_path, "my_agent.ZeroAgent", privileged=True)
    message = "privileged: true, but agent 'my_agent:ZeroAgent' is declared not privileged by"
    with pytest.raises(SubmissionError, match=message):
        check_submission(path, SCHEMA)
    with pytest.raises(SubmissionError, match="'my_agent:Nope': module 'my_agent' .* no 'Nope'"):
        check_submission(_submission(tmp_path, "my_agent.Nope", "my_agent:Nope"), SCHEMA)


def _never_constructed(self, *args, **kwargs):
    raise AssertionError("validation constructed the agent")


def test_an_agent_not_importable_here_is_taken_as_declared_and_says_so(tmp_path):
    from cortexmt.leaderboard import NOT_IMPORTABLE, agent_check_note, check_submission

    for privileged in (False, True):  # nothing here to check the flag against
        path = _submission(tmp_path, "my_agent.ZeroAgent", privileged=privileged)
        submission = check_submission(path, SCHEMA)
        assert agent_check_note(submission.data) == NOT_IMPORTABLE
    assert NOT_IMPORTABLE == "privileged as declared, agent not importable here"
    assert "my_agent" not in sys.modules
    registered = json.loads(path.read_text()) | {"agent": "random", "privileged": False}
    assert agent_check_note(registered) is None


@pytest.mark.parametrize("folder", ["my_agent:ZeroAgent", "my_agent", "ZeroAgent"])
def test_an_import_path_agent_lives_in_its_dotted_folder(tmp_path, folder):
    from cortexmt.leaderboard import SubmissionError, check_submission, submission_folder

    assert submission_folder(AGENT) == "my_agent.ZeroAgent"
    assert submission_folder("random") == "random"
    path = _submission(tmp_path, folder)
    with pytest.raises(SubmissionError, match=r"must match its folder .*'my_agent.ZeroAgent'"):
        check_submission(path, SCHEMA)


# --- --out: an existing results file is kept unless --overwrite ------------------------------


def test_an_existing_results_file_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "r.json"
    path = ["--agent-path", str(AGENT_DIR)]
    assert _eval(capsys, out, *path)[0] == 0
    first = out.read_bytes()
    code, stderr = _eval(capsys, out, *path, "--episodes", "2")  # other episodes, same file
    assert code == 1
    assert stderr == [
        f"cortexmt-eval: --out {out} already exists (an earlier run's results): name a new "
        "results file, or replace it with --overwrite (overwrite=True from Python)"
    ]
    assert out.read_bytes() == first
    assert _eval(capsys, out, *path, "--episodes", "2", "--overwrite")[0] == 0
    assert json.loads(out.read_text())["episodes_per_task"] == 2


def test_cortexmt_evaluate_keeps_an_existing_results_file_unless_overwrite(tmp_path):
    import cortexmt
    from cortexmt.evaluation import EvaluationError

    agent, out = _agent_module().ZeroAgent(), tmp_path / "r.json"
    cortexmt.evaluate(agent, tasks=[TASK], split="val", episodes=1, out=out)
    first = out.read_bytes()
    with pytest.raises(EvaluationError, match=r"already exists .*\(overwrite=True from Python\)"):
        cortexmt.evaluate(agent, tasks=[TASK], split="val", episodes=2, out=out)
    assert out.read_bytes() == first
    cortexmt.evaluate(agent, tasks=[TASK], split="val", episodes=2, out=out, overwrite=True)
    assert json.loads(out.read_text())["episodes_per_task"] == 2


def test_a_journal_without_its_results_file_still_resumes(tmp_path, capsys, monkeypatch):
    module = _agent_module()
    played: list[list[int]] = []

    def reset(self, task, seeds, simulators=None):
        played.append(list(seeds))
        if 401 in seeds and len(played) == 2:
            raise KeyboardInterrupt  # as a Ctrl-C in the run's second batch

    monkeypatch.setattr(module.ZeroAgent, "reset", reset)
    out = tmp_path / "r.json"
    run = ["--agent-path", str(AGENT_DIR), "--episodes", "2", "--batch-size", "1"]
    assert _eval(capsys, out, *run)[0] == 130
    assert not out.exists() and out.with_name("r.json.partial.sqlite").exists()
    code, stderr = _eval(capsys, out, *run)  # the same command, no --overwrite
    assert code == 0, stderr
    assert played == [[400], [401], [401]]  # the journalled batch was not played again
    assert [e["seed"] for e in json.loads(out.read_text())["tasks"][TASK]["episodes"]] == [
        400,
        401,
    ]
