"""The README stays a newcomer's page: its example is a shipped file, formatted as `shire fmt`
writes it, it fits the length the project promised, and every doc it links exists."""

from __future__ import annotations

import re
from pathlib import Path

from shire_dsl.lang import check_source
from shire_dsl.lang.format import format_source

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_the_example_is_a_shipped_file_in_canonical_form():
    blocks = re.findall(r"```intuit\n(.*?)```", README, re.S)
    assert len(blocks) == 1
    shipped = {p.read_text(): p for p in (ROOT / "intuitions").glob("*.intuit")}
    assert blocks[0] in shipped, "the README's example is not the text of a shipped .intuit file"
    path = shipped[blocks[0]]
    assert path.name in README  # the page says which file it is
    check_source(blocks[0], str(path))
    assert format_source(blocks[0], str(path)) == blocks[0]


def test_it_is_short_and_its_links_resolve():
    assert len(README.splitlines()) <= 200
    links = re.findall(r"\]\(((?:docs|benchmarks)/[^)#]+)", README)
    assert links
    for link in links:
        assert (ROOT / link).exists(), link


def test_the_two_commands_come_first():
    commands = [line.strip() for line in README.splitlines() if line.startswith("    python3 -m venv")]
    assert len(commands) == 2
    # no seed: the default (0) solves, as the report seeds do (docs/results.md)
    assert commands[0].endswith("shire train --env CartPole-v1 --intuition default --stop-on-solve")
    assert commands[1].endswith("python -m pytest")
    ci = (ROOT / ".ci" / "run").read_text()
    assert "python -m pytest" in ci and "pip install -q -e '.[dev]'" in ci


def test_benchmarks_readme_names_every_script_under_benchmarks():
    page = (ROOT / "benchmarks" / "README.md").read_text()
    scripts = [p for p in (ROOT / "benchmarks").rglob("*") if p.suffix in (".py", ".sh")]
    assert scripts
    missing = [str(p.relative_to(ROOT)) for p in scripts if f"`{p.name}`" not in page]
    assert not missing, f"benchmarks/README.md does not name {missing}"
