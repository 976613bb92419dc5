"""What docs/install.md tells a pip user holds: the extras it names exist, and the SB3
example's imports are what its extra brings (no environment is built here)."""

from __future__ import annotations

import ast
import re
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

ROOT = Path(__file__).parents[1]
#: Installed before the package, as docs/install.md says (not a dependency of it).
FIRST = {"torch", "torchvision"}


def project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def named_extras(text: str) -> set[str]:
    """The extras of every ``pip install -e '.[a,b]'`` in ``text``."""
    groups = re.findall(r"pip install -e '?\.\[([\w,-]+)\]", text)
    return {name for group in groups for name in group.split(",")}


def distribution(requirement: str) -> str:
    name = re.match(r"[A-Za-z0-9._-]+", requirement).group(0)
    return re.sub(r"[-_.]+", "-", name).lower()


def test_the_docs_name_only_extras_that_exist_and_install_md_names_them_all():
    extras = set(project()["optional-dependencies"])
    install = named_extras((ROOT / "docs" / "install.md").read_text())
    readme = named_extras((ROOT / "README.md").read_text())
    assert install <= extras and readme <= extras, (install | readme) - extras
    assert install == extras  # every extra is documented where installing is
    assert "docs/install.md" in (ROOT / "README.md").read_text()


def test_the_sb3_example_needs_only_the_package_its_extra_and_torch():
    tree = ast.parse((ROOT / "examples" / "sb3_ppo.py").read_text())
    imported = {
        alias.name.split(".")[0]
        for node in ast.walk(tree)
        if isinstance(node, ast.Import)
        for alias in node.names
    } | {
        node.module.split(".")[0]
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom) and node.module
    }
    third_party = imported - set(sys.stdlib_module_names) - {"cortexmt"} - FIRST
    wanted = {distribution(r) for r in project()["dependencies"]}
    wanted |= {distribution(r) for r in project()["optional-dependencies"]["sb3"]}
    providers = packages_distributions()  # import name -> the installed distributions
    for module in third_party:
        found = {re.sub(r"[-_.]+", "-", d).lower() for d in providers.get(module, [])}
        assert found & wanted, f"examples/sb3_ppo.py imports {module}, which [sb3] does not bring"
    assert "stable_baselines3" in third_party
