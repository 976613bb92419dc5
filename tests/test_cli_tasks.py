import importlib

import numpy as np
import pytest
from PIL import Image

from cortexmt.cli.tasks import main, wrap_label


def test_lists_every_task(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "27 tasks" in out
    assert "CortexMT/metaworld-assembly-v0" in out and "return / 10" in out


def test_filters_by_setting_and_benchmark(capsys):
    main(["--setting", "known", "--benchmark", "metaworld"])
    out = capsys.readouterr().out
    assert "5 tasks" in out and "door-open" not in out


def test_contact_sheet(tmp_path, capsys):
    target = tmp_path / "sheet.png"
    main(["--benchmark", "dmc", "--render", str(target), "--size", "24"])
    image = Image.open(target)
    assert image.size == (7 * 24, 24 + 24)  # one row of 5 tiles, label strip below
    tile = np.asarray(image)[:24, :24].reshape(-1, 3)
    assert len(np.unique(tile, axis=0)) > 10  # a real picture, not a blank tile
    assert not list(tmp_path.glob(".*.tmp*"))


@pytest.mark.parametrize("argv", [["--render", "sheet.jpg"], ["--size", "2"]])
def test_bad_arguments(argv):
    with pytest.raises(SystemExit):
        main(argv)


def test_labels_wrap_at_hyphens():
    from PIL import ImageDraw

    draw = ImageDraw.Draw(Image.new("RGB", (10, 10)))
    lines = wrap_label(draw, "metaworld-button-press-topdown-wall", 100)
    assert len(lines) == 2 and "-".join(lines) == "metaworld-button-press-topdown-wall"


@pytest.mark.parametrize(
    "command, agent",
    [
        ("cortexmt.cli.collect", []),
        ("cortexmt.cli.eval", ["--agent", "random"]),
        ("cortexmt.cli.train", ["--agent", "adapters"]),
    ],
)
def test_a_task_typo_is_a_usage_error_in_the_catalogues_words(command, agent, capsys):
    """Every command resolves ``--tasks`` through one helper: exit code 2 and the catalogue's
    message as it reads, not the quoted repr of a KeyError."""
    command_main = importlib.import_module(command).main
    with pytest.raises(SystemExit) as stopped:
        command_main([*agent, "--tasks", "metaworld-asembly"])
    assert stopped.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert "metaworld-asembly" in last and ": error: " in last
    assert not last.split(": error: ", 1)[1].startswith(("'", '"')), last


@pytest.mark.parametrize(
    "command, first",
    [
        ("cortexmt.cli.eval", ["--agent", "random"]),
        ("cortexmt.cli.viz", ["rollouts", "--agent", "random", "--out", "unused"]),
    ],
)
def test_a_malformed_agent_option_is_a_usage_error_naming_it(command, first, capsys):
    command_main = importlib.import_module(command).main
    with pytest.raises(SystemExit) as stopped:
        command_main([*first, "--agent-option", "no_equals_sign"])
    assert stopped.value.code == 2
    assert "--agent-option expects KEY=VALUE, got 'no_equals_sign'" in capsys.readouterr().err
