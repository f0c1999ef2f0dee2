"""Documents users rely on stay in step with the code."""

from pathlib import Path

from gridvision.tools import paramdoc

ROOT = Path(__file__).resolve().parents[1]


def test_params_table_is_generated_from_code():
    assert (ROOT / "docs" / "params.md").read_text() == paramdoc.render(), (
        "docs/params.md is stale: run python -m gridvision.tools.paramdoc"
    )


def test_schema_docs_match_packaged_schema():
    from importlib import resources

    packaged = resources.files("gridvision").joinpath("schema.md").read_text()
    assert (ROOT / "docs" / "schema.md").read_text() == packaged


def test_readme_commands_exist():
    readme = (ROOT / "README.md").read_text()
    assert "./run demo" in readme and "./run test" in readme
    assert (ROOT / "run").stat().st_mode & 0o111


def _markdown_tables(text: str) -> list[tuple[int, list[list[str]]]]:
    """Every GitHub-flavoured Markdown table of ``text`` as (line of its header, rows of cells);
    a cell ends at every ``|`` that is not escaped as ``\\|`` (code spans included, as GFM splits
    them too)."""
    import re

    def cells(line: str) -> list[str]:
        body = line.strip()
        body = body[1:] if body.startswith("|") else body
        body = body[:-1] if body.endswith("|") and not body.endswith("\\|") else body
        return [c.strip() for c in re.split(r"(?<!\\)\|", body)]

    lines = text.splitlines()
    tables, i = [], 0
    while i + 1 < len(lines):
        sep = lines[i + 1].strip()
        if lines[i].lstrip().startswith("|") and re.fullmatch(r"\|?(\s*:?-+:?\s*\|)+\s*:?-*:?\s*\|?", sep):
            rows, j = [cells(lines[i]), cells(lines[i + 1])], i + 2
            while j < len(lines) and lines[j].lstrip().startswith("|"):
                rows.append(cells(lines[j]))
                j += 1
            tables.append((i + 1, rows))
            i = j
        else:
            i += 1
    return tables


def test_the_table_reader_sees_a_broken_row():
    # the reader itself, on hand-made tables: a bare "|" in a cell adds a column, an escaped one does not
    good = "| a | b |\n|---|---|\n| x \\| y | z |\n"
    bad = "| a | b |\n|---|---|\n| x | y | z |\n"
    assert [len(r) for r in _markdown_tables(good)[0][1]] == [2, 2, 2]
    assert [len(r) for r in _markdown_tables(bad)[0][1]] == [2, 2, 3]


def test_params_md_tables_have_the_headers_column_count():
    text = (ROOT / "docs" / "params.md").read_text()
    tables = _markdown_tables(text)
    assert len(tables) >= 10  # every section of the rig, trajectory, incremental, motor files
    broken = [
        f"docs/params.md line {start + k}: {len(r)} cells, header {len(rows[0])}: {r[0]}"
        for start, rows in tables
        for k, r in enumerate(rows)
        if len(r) != len(rows[0])
    ]
    assert broken == []
    # the row that used to break the table: the type of an optional pair
    assert any(
        r[0] == "`principal_point_px`" and r[1] == "tuple[float, float] or None" for _, rows in tables for r in rows
    )


def test_paramdoc_takes_help_and_an_output_path(tmp_path, capsys, monkeypatch):
    import pytest

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        paramdoc.main(["--help"])
    assert exc.value.code == 0 and "usage: python -m gridvision.tools.paramdoc" in capsys.readouterr().out
    assert not (tmp_path / "--help").exists()  # it used to write a file of that name
    assert paramdoc.main([str(tmp_path / "p.md")]) == 0
    assert (tmp_path / "p.md").read_text() == paramdoc.render()


def test_config_points_at_the_generator_that_exists():
    import importlib.util

    from gridvision.core import config as _config

    assert "python -m gridvision.tools.paramdoc" in _config.__doc__ and "gridvision.docs`" not in _config.__doc__
    assert importlib.util.find_spec("gridvision.tools.paramdoc") is not None


def test_readme_library_snippets_run(tmp_path, monkeypatch):
    # every ```python block of the README that needs no user data runs as written
    import re

    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme, flags=re.S)
    runnable = [b for b in blocks if "Rotation" in b or "RigRenderer(rig)" in b]
    assert len(runnable) >= 2
    monkeypatch.chdir(tmp_path)
    for b in runnable:
        exec(compile(b, "README.md", "exec"), {})
