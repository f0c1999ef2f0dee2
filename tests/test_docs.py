"""Documents users rely on stay in step with the code."""

from pathlib import Path

from gridvision import paramdoc

ROOT = Path(__file__).resolve().parents[1]


def test_params_table_is_generated_from_code():
    assert (ROOT / "docs" / "params.md").read_text() == paramdoc.render(), \
        "docs/params.md is stale: run python -m gridvision.paramdoc"


def test_schema_docs_match_packaged_schema():
    from importlib import resources

    packaged = resources.files("gridvision").joinpath("schema.md").read_text()
    assert (ROOT / "docs" / "schema.md").read_text() == packaged


def test_readme_commands_exist():
    readme = (ROOT / "README.md").read_text()
    assert "./run demo" in readme and "./run test" in readme
    assert (ROOT / "run").stat().st_mode & 0o111
