"""The one Markdown-table writer."""

import pytest

from phrit.reports.markdown import MISSING, cell, markdown_table


def test_markdown_table_layout():
    text = markdown_table(["a", "b"], [["1", "2"], ["x", "y"]])
    assert text == "| a | b |\n|---|---|\n| 1 | 2 |\n| x | y |\n"
    assert markdown_table(["only"], []) == "| only |\n|---|\n"


def test_a_row_of_the_wrong_width_is_named():
    with pytest.raises(ValueError, match=r"row 1: 1 cells for 2 columns"):
        markdown_table(["a", "b"], [["1", "2"], ["3"]])


def test_cells():
    assert cell(None) == MISSING == "–"
    assert cell(1.23456) == "1.235" and cell(-0.25, "{:+.3f}") == "-0.250"
