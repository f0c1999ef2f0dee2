"""docs/cli.md, the command-line reference, is generated from argparse and stays in step with it."""

import re
from pathlib import Path

from gridvision.cli import build_parser, clidoc

ROOT = Path(__file__).resolve().parents[2]


def test_cli_reference_is_generated_from_the_parser():
    assert (ROOT / "docs" / "cli.md").read_text() == clidoc.render(), (
        "docs/cli.md is stale: run python -m gridvision.cli.clidoc"
    )


def _section(text: str, words: str) -> str:
    m = re.search(rf"^## {re.escape(words)} {{#[^}}]+}}\n(.*?)(?=^## |\Z)", text, flags=re.M | re.S)
    assert m, f"no section for {words!r}"
    return m.group(1)


def test_every_command_and_option_has_its_section():
    # the commands a user meets in the guide, written out here rather than read from the parser
    text = clidoc.render()
    for words in [
        "render",
        "pattern export",
        "recover",
        "inspect",
        "calibrate",
        "bench",
        "sweep",
        "compare",
        "demo",
        "warmup",
        "incremental simulate",
        "incremental recover",
        "incremental paper",
        "motor export",
        "motor allocate",
        "motor simulate",
    ]:
        _section(text, f"gridvision {words}")
    # each command's own options land in its own section, not only somewhere on the page
    assert "--min-ok" in _section(text, "gridvision recover")
    assert "--min-ok" not in _section(text, "gridvision render")
    assert "--gores" in _section(text, "gridvision pattern export")
    assert "--home" in _section(text, "gridvision calibrate")
    # every option string of every (sub)command of the parser appears in its section
    for words, _, sub in clidoc._walk(build_parser(), ["gridvision"]):
        body = _section(text, " ".join(words))
        for action in sub._actions:
            for opt in action.option_strings:
                assert opt in body, f"{' '.join(words)}: {opt} missing from docs/cli.md"


def test_width_is_pinned_whatever_the_terminal(monkeypatch):
    monkeypatch.setenv("COLUMNS", "40")
    narrow_terminal = clidoc.render()
    monkeypatch.setenv("COLUMNS", "200")
    assert clidoc.render() == narrow_terminal


def test_clidoc_writes_its_output_path(tmp_path):
    assert clidoc.main([str(tmp_path / "c.md")]) == 0
    assert (tmp_path / "c.md").read_text() == clidoc.render()
