"""The README's Python examples, run as written: a snippet that no longer works fails here.

A snippet is the ``python`` block right after a ``<!-- readme-snippet: NAME ... -->`` line.
Each is cheap as written (one reset and step; two tasks of two episodes without pixels).
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

README = Path(__file__).parents[1] / "README.md"
SNIPPET = re.compile(r"<!-- readme-snippet: (\S+)[^\n]*-->\n```python\n(.*?)\n```", re.DOTALL)


def snippets() -> dict[str, str]:
    return dict(SNIPPET.findall(README.read_text()))


def run(name: str) -> dict:
    code = snippets().get(name)
    assert code is not None, f"README.md has no snippet {name!r} (found {sorted(snippets())})"
    namespace: dict = {}
    exec(compile(code, f"README.md snippet {name}", "exec"), namespace)
    return namespace


def test_the_readme_marks_its_python_snippets():
    assert {"gymnasium", "python-api"} <= set(snippets())


def test_the_gymnasium_snippet_runs_and_shows_what_it_says():
    namespace = run("gymnasium")
    observation, info, spec = namespace["observation"], namespace["info"], namespace["spec"]
    assert observation["pixels"].shape == (3, 96, 96, 3)
    assert observation["proprio"].shape == (30,)
    assert info["is_success"] == info["success"]
    assert namespace["spec"].setting == "known" and len(namespace["ids"]) == 27
    namespace["env"].close()
    # The comment's list of TaskSpec fields names fields that exist ("split" did not).
    comment = re.search(
        r"spec = env\.unwrapped\.task\s+# the frozen TaskSpec: (.*)", README.read_text()
    )
    named = [word.strip() for word in comment.group(1).split(",") if word.strip() != "..."]
    fields = {field.name for field in dataclasses.fields(spec)}
    assert named and set(named) <= fields, set(named) - fields


def test_the_python_api_snippet_runs_and_its_aggregates_exist(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # its last line writes random.json
    namespace = run("python-api")
    results = namespace["results"]
    assert set(results["tasks"]) == {"dmc-reacher-easy", "metaworld-hammer"}
    assert set(results["aggregates"]) == {"dmc_subset", "metaworld_subset", "tasks_avg_subset"}
    # ... and the keys its comment promises are those.
    assert re.findall(r'"(\w+)": \.\.\.', snippets()["python-api"]) == list(results["aggregates"])
    assert (tmp_path / "random.json").is_file()
