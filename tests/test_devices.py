"""``cortexmt-eval --device``: names checked before anything loads, agents that take no device
refused, a CUDA device this machine lacks one line, the device recorded and journalled."""

import json
import re

import pytest
import torch

from cortexmt import devices
from cortexmt.agents import load_agent
from cortexmt.cli.eval import main as eval_main
from cortexmt.evaluation import EvalConfig

TASK = "dmc-reacher-easy"
NO_CUDA = "needs a CUDA GPU (torch.cuda.is_available() is False here)"
HAS_CUDA = "needs a machine without CUDA (a GPU is visible here)"


def _cli(capsys, *arguments: str) -> tuple[int, list[str]]:
    code = eval_main(["--tasks", TASK, "--split", "val", "--episodes", "1", *arguments])
    stderr = capsys.readouterr().err
    assert "Traceback" not in stderr
    lines = [line for line in stderr.splitlines() if not re.search(r"\d+/\d+ \[", line)]
    return code, [line for line in lines if line]


@pytest.mark.parametrize("device", ["cpu", "cuda", "cuda:0", "cuda:12"])
def test_device_names(device):
    assert devices.check_name(device) == device


@pytest.mark.parametrize("device", ["gpu", "CUDA", "cuda:", "cuda:x", "mps", ""])
def test_a_misspelt_device_is_a_usage_error(capsys, tmp_path, device):
    with pytest.raises(SystemExit) as stopped:
        eval_main(["--agent", "random", "--device", device, "--out", str(tmp_path / "r.json")])
    assert stopped.value.code == 2
    assert "device must be cpu | cuda | cuda:N" in capsys.readouterr().err


def test_an_agent_without_torch_takes_no_device_but_the_cpu(capsys, tmp_path):
    assert load_agent("random", device="cpu").config() == {"seed": 0}
    out = str(tmp_path / "r.json")
    code, lines = _cli(capsys, "--agent", "random", "--device", "cuda", "--out", out)
    assert code == 1
    assert lines == [
        "cortexmt-eval: agent 'random' takes no device (its constructor has no device "
        "parameter), so it runs on the CPU: leave out --device cuda"
    ]
    with pytest.raises(SystemExit):  # a usage error: the device is the harness's option
        eval_main(["--agent", "adapters", "--agent-option", "device=cuda", "--out", out])
    assert "not an agent option: use --device" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(torch.cuda.is_available(), reason=HAS_CUDA)
@pytest.mark.parametrize("agent", ["adapters", "single-task-cls"])
def test_cuda_on_a_machine_without_it_is_one_line(capsys, tmp_path, agent):
    out = tmp_path / "r.json"
    code, lines = _cli(capsys, "--agent", agent, "--device", "cuda", "--out", str(out))
    assert code == 1 and len(lines) == 1
    assert lines[0].startswith("cortexmt-eval: --device cuda: CUDA is not available on this")
    assert list(tmp_path.iterdir()) == []  # refused before the journal or the agent


def test_the_device_is_recorded_and_part_of_the_journal(capsys, tmp_path):
    out = tmp_path / "r.json"
    assert _cli(capsys, "--agent", "random", "--out", str(out))[0] == 0
    assert json.loads(out.read_text())["hardware"]["device"] == "cpu"
    config = EvalConfig(agent="adapters", tasks=(TASK,))
    assert "device" not in config.fingerprint()  # journals from before --device still resume
    assert EvalConfig(agent="adapters", tasks=(TASK,), device="cuda:1").fingerprint()["device"]


@pytest.mark.skipif(not torch.cuda.is_available(), reason=NO_CUDA)
def test_a_cuda_run_records_its_gpu(capsys, tmp_path):
    out = tmp_path / "r.json"
    command = ["--agent", "single-task-cls", "--device", "cuda", "--image-size", "96"]
    assert _cli(capsys, *command, "--out", str(out))[0] == 0
    hardware = json.loads(out.read_text())["hardware"]
    assert hardware["device"] == "cuda" and hardware["gpu"] == torch.cuda.get_device_name(0)
    with pytest.raises(devices.DeviceError, match="CUDA device"):
        devices.check_available(f"cuda:{torch.cuda.device_count()}")
