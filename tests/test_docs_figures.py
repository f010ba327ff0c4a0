"""The figures the docs quote are what the code prints (``omni-nav docs-figures``)."""

from __future__ import annotations

import pytest

from scripts import docs_figures
from scripts.cli import UserError

FAST = [name for name, s in docs_figures.SECTIONS.items() if not s.slow]


@pytest.mark.parametrize("name", FAST)
def test_docs_quote_what_the_jobs_print(name) -> None:
    page = docs_figures.DOCS / docs_figures.SECTIONS[name].page
    quoted = docs_figures.block(page.read_text(), name)
    assert quoted is not None, f"{page} has no docs-figures:{name} block"
    assert quoted == docs_figures.render(name), (
        f"docs/{docs_figures.SECTIONS[name].page} block {name!r} is stale: run make docs-figures")


def test_every_section_has_its_block_and_blocks_are_replaced_in_place() -> None:
    for name, s in docs_figures.SECTIONS.items():
        assert docs_figures.block((docs_figures.DOCS / s.page).read_text(), name) is not None
    text = "a\n<!-- docs-figures:x -->\nold\n<!-- /docs-figures:x -->\nb\n"
    assert docs_figures.replace_block(text, "x", "new 1\nnew 2") == (
        "a\n<!-- docs-figures:x -->\nnew 1\nnew 2\n<!-- /docs-figures:x -->\nb\n")
    with pytest.raises(UserError, match="no block"):
        docs_figures.replace_block(text, "y", "z")


def test_check_reports_a_stale_block(tmp_path, monkeypatch) -> None:
    (tmp_path / "calibration.md").write_text(
        "<!-- docs-figures:odometry-window -->\n| old |\n<!-- /docs-figures:odometry-window -->\n")
    monkeypatch.setitem(docs_figures.SECTIONS, "odometry-window", docs_figures.Section(
        "calibration.md", False, lambda: "| new |"))
    assert docs_figures.check(["odometry-window"], docs=tmp_path) == ["odometry-window"]
    assert docs_figures.check(["odometry-window"], docs=tmp_path, write=True) == [
        "odometry-window"]
    assert docs_figures.check(["odometry-window"], docs=tmp_path) == []
