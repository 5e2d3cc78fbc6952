"""SAFETY.md names real tests: every promise's proof exists, in the file it names."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SAFETY = (ROOT / "SAFETY.md").read_text(encoding="utf-8")


def _tests_by_file() -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    for path in (ROOT / "tests").glob("test_*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        found[path.name] = {node.name for node in ast.walk(tree)
                            if isinstance(node, ast.FunctionDef) and node.name.startswith("test_")}
    return found


def _sections() -> list[tuple[str, str]]:
    parts = re.split(r"^## (\d+\. .+)$", SAFETY, flags=re.M)
    return list(zip(parts[1::2], parts[2::2]))


def test_every_test_safety_md_names_exists_in_its_file():
    tests = _tests_by_file()
    every = set().union(*tests.values())
    missing = []
    for section, body in _sections():
        current = None
        for match in re.finditer(r"`(test_\w+\.py)(?:::(test_\w+))?`|`(test_\w+)`", body):
            file, name, bare = match.groups()
            if file is not None:
                assert file in tests, f"{section}: no file tests/{file}"
                current = file
                if name is not None and name not in tests[file]:
                    missing.append(f"{section}: {file}::{name}")
            elif bare not in (tests.get(current, set()) if current else every):
                missing.append(f"{section}: {current or '?'}::{bare}")
    assert not missing, "SAFETY.md names tests that do not exist:\n" + "\n".join(missing)


def test_every_promise_names_at_least_one_test():
    sections = _sections()
    assert len(sections) >= 10
    for section, body in sections:
        assert re.search(r"`test_\w+", body), f"promise without a test: {section}"
