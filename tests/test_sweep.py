"""Sweep files (``cortexmt-eval --sweep``): each run written as its own command would write it,
and every bad file or entry refused in one line naming the file and the entry."""

import json
import re
import shlex

import pytest

from cortexmt.cli.eval import _without_option
from cortexmt.cli.eval import main as eval_main

TASK = "dmc-reacher-easy"
SHARED = ["--tasks", TASK, "--split", "val", "--episodes", "1", "--threads", "1"]


def _cli(capsys, *arguments: str) -> tuple[int, list[str]]:
    code = eval_main([*SHARED, *arguments])
    stderr = capsys.readouterr().err
    assert "Traceback" not in stderr
    lines = [line for line in stderr.splitlines() if not re.search(r"\d+/\d+ \[", line)]
    return code, [line for line in lines if line]


def test_each_run_of_a_sweep_is_the_run_its_recorded_command_makes(capsys, tmp_path):
    outs = [tmp_path / "a" / "seed0.json", tmp_path / "seed3.json"]
    runs = [{"agent": "random", "out": str(outs[0])}]
    runs.append({"agent": "random", "agent_options": {"seed": "3"}, "out": str(outs[1])})
    sweep = tmp_path / "sweep.json"
    sweep.write_text(json.dumps({"runs": runs}))
    code, _ = _cli(capsys, "--sweep", str(sweep))
    assert code == 0
    for out in outs:
        results = json.loads(out.read_text())
        command = shlex.split(results["command"])
        assert command[: 1 + len(SHARED)] == ["cortexmt-eval", *SHARED]  # the shared options,
        assert "--sweep" not in command and command[-2:] == ["--out", str(out)]  # then its own
        alone = tmp_path / f"alone-{out.stem}.json"
        assert eval_main([*command[1:-1], str(alone)]) == 0
        assert json.loads(alone.read_text())["tasks"] == results["tasks"]
    assert json.loads(outs[1].read_text())["agent_options"] == {"seed": "3"}
    assert not list(tmp_path.rglob("*.partial.*"))


GOOD = '[[runs]]\nagent = "random"\nout = "a.json"\n'


@pytest.mark.parametrize(
    "name, text, message",
    [
        ("none.toml", None, "no such file"),
        ("sweep.yaml", "runs: []", "a sweep file is .toml or .json"),
        ("sweep.toml", "[[runs]\nagent = 1", r"not valid TOML \(.*line 1"),
        ("sweep.json", '{"runs": [', r"not valid JSON \(.*line 1"),
        ("sweep.toml", "", "expected a non-empty list of runs"),
        ("sweep.json", '{"runs": [], "more": 1}', "expected a non-empty list of runs"),
        ("sweep.json", '{"runs": ["random"]}', "entry 1: expected a table of agent, out"),
        ("sweep.toml", GOOD + '[[runs]]\nagent = "random"\nouts = "b.json"\n', "entry 2: unknown"),
        ("sweep.toml", GOOD + '[[runs]]\nagent = "random"\n', "entry 2: no 'out'"),
        ("sweep.toml", '[[runs]]\nagent = 3\nout = "a.json"\n', "entry 1: agent must be a non"),
        ("sweep.toml", '[[runs]]\nagent = "nope"\nout = "a.json"\n', "entry 1: no agent named"),
        (
            "sweep.toml",
            GOOD + '[[runs]]\nagent = "random"\nout = "b.json"\ncheckpoint = "no.bin"\n',
            "entry 2: checkpoint no.bin: no such file",
        ),
        (
            "sweep.toml",
            '[[runs]]\nagent = "random"\nout = "a.json"\nagent_options = { seed = 1.5 }\n',
            "entry 1: agent option 'seed' must be a string",
        ),
        ("sweep.toml", GOOD + '[[runs]]\nagent = "random"\nout = "a.json"\n', "entries 1 and 2 "),
        (
            "sweep.toml",
            GOOD + '[[runs]]\nagent = "random"\nout = "b.json"\n',
            "entries 1 and 2 are the same run",
        ),
    ],
    ids=[
        "missing",
        "suffix",
        "toml",
        "json",
        "no-runs",
        "extra-key",
        "not-a-table",
        "unknown-field",
        "no-out",
        "agent-type",
        "unknown-agent",
        "checkpoint",
        "option-type",
        "same-out",
        "same-run",
    ],
)
def test_a_bad_sweep_file_is_one_line_naming_file_and_entry(
    capsys, tmp_path, monkeypatch, name, text, message
):
    monkeypatch.chdir(tmp_path)
    if text is not None:
        (tmp_path / name).write_text(text)
    code, lines = _cli(capsys, "--sweep", name)
    assert code == 1 and len(lines) == 1, lines
    assert re.match(rf"cortexmt-eval: {re.escape(name)}: .*{message}", lines[0]), lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ([name] if text is not None else [])


@pytest.mark.parametrize("option", [["--agent", "random"], ["--out", "r.json"], ["--video", "v"]])
def test_a_single_run_option_beside_a_sweep_is_a_usage_error(capsys, tmp_path, option):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(GOOD)
    with pytest.raises(SystemExit) as stopped:
        eval_main([*SHARED, "--sweep", str(sweep), *option])
    assert stopped.value.code == 2
    assert f"{option[0]} belongs to a single run" in capsys.readouterr().err


def test_the_sweep_option_is_left_out_however_it_was_written():
    argv = ["--tasks", TASK, "--sweep", "s.toml", "--sw=t.toml", "--swe", "u.json", "--episodes"]
    assert _without_option(argv + ["2"], "--sweep") == ["--tasks", TASK, "--episodes", "2"]
