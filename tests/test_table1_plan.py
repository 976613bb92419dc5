"""The Table 1 run plan (``runs/table1/plan.tsv``) and its runner: every planned command is
one the CLIs accept, every job's needs are made by an earlier job (or are committed), and
the runner runs each job once, in dependency order, from two processes at once, and stops
with its whole job."""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
from pathlib import Path

import pytest
from waiting import wait_until

from cortexmt.cli import eval as eval_cli
from cortexmt.cli import train as train_cli
from cortexmt.policies.paper.numbers import table1_row

ROOT = Path(__file__).parents[1]
PLAN = ROOT / "runs" / "table1" / "plan.tsv"
RUNNER = ROOT / "runs" / "table1" / "run.sh"


def jobs(path=PLAN):
    rows = [line.split("\t") for line in path.read_text().splitlines() if not line.startswith("#")]
    assert all(len(row) == 4 for row in rows), [row for row in rows if len(row) != 4]
    return rows


def arguments(command, home="/h"):
    """The arguments of a planned command's CLI call (the collections' shell glue left out)."""
    words = shlex.split(command.split(" && ")[0].replace("$H", home))
    return words[0], words[1:]


def test_job_names_are_unique_and_every_need_is_made_earlier_or_committed():
    made, names = set(), []
    for name, needs, creates, _ in jobs():
        names.append(name)
        for need in [] if needs == "-" else needs.split():
            assert need in made or (ROOT / need).exists(), f"{name} needs {need}, made by no job"
        made.add(creates)
    assert len(names) == len(set(names))


def test_a_training_job_is_done_only_once_its_validation_has_ended():
    """A run writes its epoch file before validating it; marking a job done by that file
    let a validation cut short pass as finished (the runner would never resume it). So a
    job is marked by what its validation writes last: ``best.safetensors`` for a run that
    validates to choose its epoch, ``val.json`` for one that keeps its last epoch (which
    is saved as ``best.safetensors`` before it is validated)."""
    from cortexmt.policies import train_config_class

    for name, _, creates, command in jobs():
        program, argv = arguments(command)
        if program == "cortexmt-train":
            workdir = argv[argv.index("--workdir") + 1]
            agent = argv[argv.index("--agent") + 1]
            last = "val.json" if train_config_class(agent).keeps_last_epoch else "best.safetensors"
            assert creates.replace("$H", "/h") == f"{workdir}/{last}", name


@pytest.mark.parametrize("name, command", [(row[0], row[3]) for row in jobs()])
def test_every_planned_command_is_accepted_by_its_cli(name, command):
    program, argv = arguments(command)
    if program == "cortexmt-train":
        args = train_cli.build_parser().parse_args(argv)
        own = train_cli.ADAPTERS_ONLY if args.agent == "adapters" else {}
        if args.agent != "adapters":
            assert all(getattr(args, n) is None for n in train_cli.ADAPTERS_ONLY.values()), name
        names = (own | train_cli.SHARED).values()
        values = {n: getattr(args, n) for n in names if getattr(args, n) is not None}
        train_cli._config(args.agent, ("adroit-pen",), values)  # presets and numbers checked
    elif program == "cortexmt-eval":
        parser = eval_cli._parser()
        config, out = eval_cli._config(parser, parser.parse_args(argv), argv)
        assert out.startswith(f"leaderboard/submissions/{config.agent}/")
        assert config.split == "test" and config.episodes >= 20
    else:
        assert program == "cortexmt-collect", name


def test_the_known_task_test_runs_cover_every_row_of_table_1():
    """The rows each planned test run will stand for, read as the leaderboard will read its
    results: the preset from the training command its checkpoint comes from."""
    presets = {}
    for _, _, creates, command in jobs():
        program, argv = arguments(command)
        if program == "cortexmt-train":
            args = train_cli.build_parser().parse_args(argv)
            presets[creates.replace("$H", "/h")] = (args.agent, args.preset)
    presets |= {
        "policies/weights/adapters-cpu.safetensors": ("adapters", "c-middle-c-top-last4"),
        "policies/weights/adapters-no-adapters-cpu.safetensors": ("adapters", "no-adapters"),
    }
    rows = []
    for _, _, _, command in jobs():
        program, argv = arguments(command)
        if program != "cortexmt-eval" or "--fewshot-demos" in argv:
            continue
        args = eval_cli._parser().parse_args(argv)
        agent, preset = presets.get(args.checkpoint, (args.agent, None))
        options = dict(option.split("=", 1) for option in args.agent_option or [])
        data = {
            "agent": agent,
            "agent_options": options,
            "config": {"training": {"train": {"preset": preset}}},
        }
        rows.append(table1_row(data))
    counts = {row: rows.count(row) for row in set(rows)}
    assert counts == {"a": 3, "b": 3, "c": 1, "d": 3, "e": 1, "f": 3, "g": 3, "h": 3, None: 3}


def run(plan, home, *extra, path=None, cwd=None, done_in=None, sigint=None):
    """The runner on ``plan``; ``sigint``: its SIGINT disposition, ``signal.SIG_IGN`` as a
    script's ``nohup ... &`` starts it (its jobs inherit it), ``signal.SIG_DFL`` as a
    terminal's foreground starts it (else: this process's, which a CI may have ignored)."""
    env = {**os.environ, "TABLE1_PLAN": str(plan), "CORTEXMT_HOME": str(home)}
    if path is not None:  # programs found first (stand-ins for the CLIs)
        env["PATH"] = f"{path}{os.pathsep}{env['PATH']}"
    if done_in is not None:
        env["TABLE1_DONE_IN"] = str(done_in)
    disposition = None if sigint is None else (lambda: signal.signal(signal.SIGINT, sigint))
    return subprocess.Popen(
        ["bash", str(RUNNER), *extra],
        env=env,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=disposition,
    )


def write_plan(path, rows):
    path.write_text(
        "# name\tneeds\tcreates\tcommand\n" + "".join("\t".join(r) + "\n" for r in rows)
    )


def test_two_runners_run_each_job_once_in_dependency_order(tmp_path):
    home, plan = tmp_path / "home", tmp_path / "plan.tsv"
    ran = tmp_path / "ran.txt"
    write_plan(
        plan,
        [
            ("slow", "-", "$H/slow", f"sleep 1; echo slow >> {ran}; touch $H/slow"),
            ("after-slow", "$H/slow", "$H/after", f"echo after-slow >> {ran}; touch $H/after"),
            ("other", "-", "$H/other", f"echo other >> {ran}; touch $H/other"),
        ],
    )
    runners = [run(plan, home) for _ in range(2)]
    outputs = [r.communicate(timeout=60)[0] for r in runners]
    assert [r.returncode for r in runners] == [0, 0], outputs
    order = ran.read_text().split()
    assert sorted(order) == ["after-slow", "other", "slow"]  # each once, by two processes
    assert order.index("slow") < order.index("after-slow")
    status = run(plan, home, "--status").communicate(timeout=30)[0].split("\n")
    assert [line.split()[0] for line in status if line] == ["done"] * 3


def test_a_failed_job_stops_the_runner_and_a_dead_runners_lock_is_taken_over(tmp_path):
    home, plan = tmp_path / "home", tmp_path / "plan.tsv"
    write_plan(
        plan,
        [
            ("stale", "-", "$H/stale", "touch $H/stale"),
            ("fails", "-", "$H/never", "exit 3"),
            ("later", "-", "$H/later", "touch $H/later"),
        ],
    )
    lock = home / "table1" / "locks" / "stale"
    lock.mkdir(parents=True)
    (lock / "pid").write_text("999999999\n")  # no such process: a runner that died
    runner = run(plan, home)
    output = runner.communicate(timeout=60)[0]
    assert runner.returncode == 3 and "stopping: fails failed" in output
    assert (home / "stale").exists() and not (home / "later").exists()


def test_status_shows_a_running_jobs_progress_and_an_interrupted_runs_journal(tmp_path):
    import sqlite3

    home, plan = tmp_path / "home", tmp_path / "plan.tsv"
    write_plan(
        plan,
        [
            ("playing", "-", "$H/a.json", "true"),
            ("stopped", "-", "$H/b.json", "true"),
            ("validating", "-", "$H/epoch015", "true"),
        ],
    )
    logs = home / "table1" / "logs"
    logs.mkdir(parents=True)
    for name in ("playing", "validating"):
        lock = home / "table1" / "locks" / name
        lock.mkdir(parents=True)
        (lock / "pid").write_text(f"{os.getpid()}\n")  # a live process holds it
    (home / "epoch015").touch()  # its mark made, the job still on (a run validating it)
    bars = ["adapters:   3%| | 10/360 [01:04<37:41, 6.46s/ep]", "  6%| | 20/360 [02:30<43:49]"]
    (logs / "playing.log").write_text("\r".join(bars))
    with sqlite3.connect(home / "b.json.partial.sqlite") as db:
        db.execute("CREATE TABLE batches (task TEXT, seeds TEXT, episodes TEXT)")
        db.executemany("INSERT INTO batches VALUES (?, ?, ?)", [("t", "[]", "[]")] * 3)
    status = run(plan, home, "--status").communicate(timeout=30)[0].splitlines()
    assert status == [
        "running  playing (20/360 [02:30<43:49])",
        "ready    stopped (3 batches journalled)",
        "running  validating",
    ]


def test_a_finished_training_runs_record_is_kept_beside_the_plan(tmp_path):
    import hashlib
    import json

    home, plan, bin_dir = tmp_path / "home", tmp_path / "plan.tsv", tmp_path / "bin"
    bin_dir.mkdir()
    stand_in = bin_dir / "cortexmt-train"  # writes what each agent's training run writes
    stand_in.write_text(
        '#!/usr/bin/env bash\nw="${@: -1}"; mkdir -p "$w"; echo loss > "$w/log.csv"\n'
        'echo a > "$w/val.json"; echo b > "$w/val-epoch001.json"\n'
        'printf w > "$w/best.safetensors"\n'
    )
    stand_in.chmod(0o755)
    command = "cortexmt-train --seed 1 --workdir $H/run"
    write_plan(plan, [("trained", "-", "$H/run/best.safetensors", command)])
    runner = run(plan, home, path=bin_dir)
    assert runner.wait(timeout=60) == 0, runner.stdout.read()
    record = tmp_path / "trained"
    assert sorted(p.name for p in record.iterdir()) == [
        "checkpoints.sha256.json",
        "command.txt",
        "log.csv",
        "val-epoch001.json",
        "val.json",
    ]
    assert (record / "command.txt").read_text() == command.replace("$H", "~/.cache/cortexmt") + "\n"
    hashes = json.loads((record / "checkpoints.sha256.json").read_text())
    assert hashes == {"best.safetensors": hashlib.sha256(b"w").hexdigest()}


def test_a_recorded_training_run_whose_weights_are_gone_is_not_trained_again(tmp_path):
    home, plan = tmp_path / "home", tmp_path / "plan.tsv"
    write_plan(
        plan,
        [
            ("trained", "-", "$H/run/best.safetensors", "touch trained-again"),
            ("its-test", "$H/run/best.safetensors", "$H/t.json", "touch $H/t.json"),
        ],
    )
    (tmp_path / "trained").mkdir()
    (tmp_path / "trained" / "checkpoints.sha256.json").write_text("{}")
    runner = run(plan, home, cwd=tmp_path)
    assert runner.wait(timeout=60) == 0, runner.stdout.read()
    assert not (tmp_path / "trained-again").exists()
    status = run(plan, home, "--status").communicate(timeout=30)[0].splitlines()
    assert status == [
        "done     trained (recorded; $H/run/best.safetensors is gone)",
        "waiting  its-test (needs $H/run/best.safetensors)",
    ]


def test_a_results_file_already_in_the_main_checkout_is_not_played_again(tmp_path):
    home, plan = tmp_path / "home", tmp_path / "plan.tsv"
    worktree, main = tmp_path / "worktree", tmp_path / "main"
    (main / "results").mkdir(parents=True)
    (main / "results" / "copied.json").write_text("{}")
    worktree.mkdir()
    write_plan(
        plan,
        [
            ("copied", "-", "results/copied.json", "touch played-again"),
            ("new", "-", "results/new.json", "mkdir -p results && touch results/new.json"),
        ],
    )
    runner = run(plan, home, cwd=worktree, done_in=main)
    assert runner.wait(timeout=60) == 0, runner.stdout.read()
    assert not (worktree / "played-again").exists()
    assert (worktree / "results" / "new.json").exists()
    status = run(plan, home, "--status", cwd=worktree, done_in="").communicate(timeout=30)[0]
    assert status.splitlines() == ["ready    copied", "done     new"]  # none named: here only


def test_a_job_that_ends_without_making_its_mark_stops_the_runner(tmp_path):
    home, plan = tmp_path / "home", tmp_path / "plan.tsv"
    write_plan(plan, [("unmarked", "-", "$H/never", "true"), ("later", "-", "$H/l", "touch $H/l")])
    output = run(plan, home).communicate(timeout=60)[0]  # it was taken again and again
    assert f"stopping: unmarked exited 0 without making {home}/never" in output
    assert output.count("start unmarked") == 1 and not (home / "l").exists()


def live_processes_of_group(pgid):
    """The pids of the process group that are neither gone nor zombies (a zombie, dead but
    not yet reaped by init, still counts for ``killpg``)."""
    live = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] not in "ZX":
            live.append(int(stat.parent.name))
    return live


@pytest.mark.parametrize("how", ["--stop", "Ctrl-C"])
def test_stopping_a_runner_stops_its_whole_job_and_starts_no_other(tmp_path, how):
    home, plan = tmp_path / "home", tmp_path / "plan.tsv"
    group = home / "group"  # the job's shell writes its pid, its process group's id
    write_plan(
        plan,
        [
            ("long", "-", "$H/long", f"echo $$ > {group}; sleep 120; touch $H/long"),
            ("next", "-", "$H/next", "touch $H/next"),
        ],
    )
    # Started from a script in the background, the runner and its jobs ignore SIGINT: only
    # --stop reaches them; Ctrl-C is for a runner in a terminal's foreground.
    runner = run(plan, home, sigint=signal.SIG_IGN if how == "--stop" else signal.SIG_DFL)
    wait_until(lambda: group.exists() and group.stat().st_size, 30, lambda: "no pid from the job")
    pgid = int(group.read_text())
    if how == "--stop":
        stopper = run(plan, home, "--stop").communicate(timeout=150)[0]
        assert f"stopping long (runner {runner.pid})" in stopper
    else:
        runner.send_signal(signal.SIGINT)
    output = runner.communicate(timeout=60)[0]
    assert runner.returncode == 143 and "stopped during long" in output, output
    left = lambda: live_processes_of_group(pgid)  # noqa: E731 - the sleep goes with its shell
    wait_until(lambda: not left(), 10, lambda: f"left running: {left()}")
    assert not (home / "next").exists() and not (home / "table1" / "locks" / "long").exists()
    status = run(plan, home, "--status").communicate(timeout=30)[0].splitlines()
    assert status == ["ready    long", "ready    next"]


def test_stop_says_so_when_no_runner_is_running(tmp_path):
    home, plan = tmp_path / "home", tmp_path / "plan.tsv"
    write_plan(plan, [("job", "-", "$H/x", "touch $H/x")])
    stopper = run(plan, home, "--stop")
    assert stopper.communicate(timeout=30)[0] == "no runner is running\n"
    assert stopper.returncode == 0 and not (home / "x").exists()
