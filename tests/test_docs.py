"""The documents keep the project's 100-column lines, as the code does (ruff checks that)."""

import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("path", DOCUMENTS, ids=lambda path: path.name)
def test_document_lines_fit_100_columns(path):
    # A Markdown table's row cannot be wrapped, so rows are left out.
    long = [f"{path.name}:{number}: {len(line)} columns"
            for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
            if len(line) > 100 and not line.startswith("|")]
    assert not long, "\n".join(long)
