"""Quiet by default: no third-party notice on stderr, no ``__del__`` errors at exit.

Each check runs a fresh interpreter, since both happen once per process (the notice at
gymnasium-robotics' import, the errors at interpreter shutdown).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

from conftest import TEST_IMAGE_SIZE

NOTICE = "reward functions were updated in v1.2.1"


def run_python(code: str, timeout: float = 240) -> str:
    """Runs ``code`` in a fresh interpreter; returns its stderr."""
    result = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stderr


def test_adroit_make_prints_no_reward_notice():
    stderr = run_python(
        f"""
        import gymnasium as gym
        import cortexmt

        for task in ("adroit-pen", "adroit-relocate"):
            env = gym.make(cortexmt.get_task(task).env_id, image_size={TEST_IMAGE_SIZE})
            env.reset(seed=0)
            env.close()
        """
    )
    assert NOTICE not in stderr
    assert stderr == ""


def test_the_notice_reaches_those_who_turn_info_logging_on():
    stderr = run_python(
        f"""
        import logging
        logging.basicConfig(level=logging.INFO)
        import gymnasium as gym
        import cortexmt

        gym.make(cortexmt.get_task("adroit-pen").env_id, image_size={TEST_IMAGE_SIZE})
        """
    )
    lines = [line for line in stderr.splitlines() if NOTICE in line]
    assert len(lines) == 1 and lines[0].startswith("INFO:cortexmt.envs.adroit:")


def test_other_notifications_still_print():
    """Only the reward notice is held back: another one for the same version still prints."""
    stderr = run_python(
        """
        from farama_notifications import notifications
        from importlib.metadata import version
        notifications.setdefault("gymnasium_robotics", {})
        notifications["gymnasium_robotics"][version("gymnasium_robotics")] = "another notice"
        import cortexmt
        import gymnasium_robotics
        """
    )
    assert "another notice" in stderr


def test_unclosed_envs_exit_without_errors():
    """A script that never calls ``env.close()`` (one env of each simulator, rendered)."""
    stderr = run_python(
        f"""
        import gymnasium as gym
        import cortexmt

        envs = []
        for task in ("adroit-pen", "dmc-reacher-easy", "metaworld-drawer-open"):
            envs.append(gym.make(cortexmt.get_task(task).env_id, image_size={TEST_IMAGE_SIZE}))
            envs[-1].reset(seed=0)
        dropped = gym.make(cortexmt.get_task("dmc-reacher-easy").env_id, image_size=16)
        dropped.reset(seed=0)
        del dropped  # collected now: its renderer is closed then, not at exit
        """
    )
    assert "Traceback" not in stderr and "Exception ignored" not in stderr, stderr
    assert stderr == ""
