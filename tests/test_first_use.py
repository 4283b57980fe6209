"""What a new user meets first: the README, docs/, the FMU's descriptions, progress output.

References: the files themselves (every relative link must resolve inside the
repository, none may leave it), the FMU's declared ranges (a description must
state the declared maximum), and a counted iteration (the progress report).
"""
from __future__ import annotations

import io
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ("interface.md", "algorithm.md", "misprints.md")
_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _markdown_files() -> list[Path]:
    return [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))


def test_docs_exist_and_the_readme_points_to_each():
    readme = (ROOT / "README.md").read_text()
    for name in DOCS:
        assert (ROOT / "docs" / name).is_file(), name
        assert f"(docs/{name})" in readme, name


@pytest.mark.parametrize("path", _markdown_files(), ids=lambda p: p.name)
def test_every_link_stays_in_the_repository_and_resolves(path):
    text = path.read_text()
    assert "../shared" not in text and "CONTRACT.md" not in text and "/work/" not in text
    for target in _LINK.findall(text):
        assert "://" not in target and not target.startswith("mailto:"), (path.name, target)
        file_part = target.split("#", 1)[0]
        if file_part:
            resolved = (path.parent / file_part).resolve()
            assert resolved.is_file(), (path.name, target)
            assert ROOT in resolved.parents, (path.name, target)


def test_readme_quick_start_is_exactly_two_commands():
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)```", section, re.S)
    commands = [[ln for ln in b.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
                for b in blocks]
    assert len(commands) == 2 and all(len(c) == 1 for c in commands), commands


@pytest.mark.parametrize("capacity", [4, 8, 12])
def test_order_parameter_descriptions_state_the_declared_maximum(capacity):
    from fmu_src.sac_controller_slave import controller_variables

    rows = {v.name: v for v in controller_variables(capacity)}
    for name in ("n_max", "n_init"):
        v = rows[name]
        assert v.max == capacity
        assert f"allowed [1, {capacity}]" in v.description, v.description


def test_progress_in_a_log_reports_count_elapsed_and_remaining():
    from fmu_src.master import progress

    stream = io.StringIO()
    items = list(progress(range(20), 20, "study", stream=stream))
    assert items == list(range(20))               # every item passed through, in order
    lines = stream.getvalue().splitlines()
    assert lines[0] == "study: 20 to do"
    # one line per tenth of the items
    done = [int(re.match(r"study: (\d+)/20 ", ln).group(1)) for ln in lines[1:]]
    assert done == list(range(2, 21, 2))
    assert re.fullmatch(r"study: 10/20 \(50%\), \d+ s elapsed, about \d+ s left", lines[5])
    assert re.fullmatch(r"study: 20/20 \(100%\), \d+ s elapsed", lines[-1])
    # disabled: silent
    stream = io.StringIO()
    assert list(progress(range(3), 3, "quiet", enabled=False, stream=stream)) == [0, 1, 2]
    assert stream.getvalue() == ""


def test_nothing_in_the_repository_points_outside_it():
    skip = {".git", ".venv", "dist", "results", "build", "__pycache__", ".pytest_cache",
            ".hypothesis"}
    refs = ("../" + "shared", "/work/" + "shared", "CONTRACT" + ".md", "paper-notes" + ".md",
            "pythonfmu-notes" + ".md")
    bad = []
    for f in ROOT.rglob("*"):
        rel = f.relative_to(ROOT)
        if (not f.is_file() or any(p in skip or p.endswith(".egg-info") for p in rel.parts)
                or f.suffix not in (".py", ".md", ".toml", ".c", ".txt", ".cfg", ".ini", "")):
            continue
        if rel.parts[0] == "tests" and f.name in ("test_first_use.py", "test_layers.py"):
            continue    # these two test for the strings themselves
        text = f.read_text(encoding="utf-8", errors="replace")
        bad += [(str(rel), r) for r in refs if r in text]
    assert not bad, bad
