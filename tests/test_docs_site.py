"""The docs site's structure stays in step with the package: every module has its API section,
every nav entry is a page, and the README stays a front page."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "gridvision"


def test_every_module_has_an_api_section():
    missing = []
    for init in sorted(SRC.glob("*/__init__.py")):
        pkg = init.parent.name
        page = ROOT / "docs" / "api" / f"{pkg}.md"
        text = page.read_text() if page.exists() else ""
        for mod in [f"gridvision.{pkg}"] + [
            f"gridvision.{pkg}.{p.stem}"
            for p in sorted(init.parent.glob("*.py"))
            if p.stem not in ("__init__", "__main__")
        ]:
            if not re.search(rf"^::: {re.escape(mod)}\s*$", text, flags=re.M):
                missing.append(f"docs/api/{pkg}.md: no '::: {mod}'")
    assert missing == []


def test_nav_lists_pages_that_exist_and_every_api_page():
    nav = [
        m
        for line in (ROOT / "mkdocs.yml").read_text().splitlines()
        if not line.lstrip().startswith("#")
        for m in re.findall(r":\s*(\S+\.md)\s*$", line)
    ]
    assert len(nav) >= 30
    assert [p for p in nav if not (ROOT / "docs" / p).exists()] == []
    assert {f"api/{p.parent.name}.md" for p in SRC.glob("*/__init__.py")} <= set(nav)
    for page in ("params.md", "schema.md", "conventions.md", "cli.md", "derivations.md", "motor.md", "contributing.md"):
        assert page in nav


def test_readme_is_a_front_page():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 250
    assert readme.count("![") == 1  # one picture
    # its links into the docs resolve
    links = re.findall(r"\]\((docs/[^)#]+)", readme)
    assert len(links) >= 20 and [p for p in links if not (ROOT / p).exists()] == []
