"""The report in headless Chromium: every section rendered, every figure drawn, no console error.

Skipped, saying why, where no Chromium is installed (.ci/run installs Debian's where apt can)."""

from __future__ import annotations

from pathlib import Path

import pytest

from curation.report import ReportConfig, build_report
from curation.report.browser import check_page, find_chromium
from curation.report.render import SECTIONS

CHROMIUM = find_chromium()
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="no headless Chromium (apt-get install chromium, or set CURATION_CHROMIUM)")


def test_report_renders_in_chromium_without_errors(two_nights_src: Path, tmp_path: Path) -> None:
    page = build_report(two_nights_src, out=tmp_path / "report.html", config=ReportConfig(map_states=2000))
    seen = check_page(CHROMIUM, Path(str(page)))
    assert seen.errors == []
    assert seen.sections == {sid: True for sid, _, _ in SECTIONS}
    assert seen.page_rendered
    # map, both browsers' two figures, selection, coverage, nights (no retraining run on this lake)
    assert seen.plots == seen.plots_drawn == 8


def test_a_script_error_is_seen(two_nights_src: Path, tmp_path: Path) -> None:
    """The check itself: a page whose figures are broken reports the error and no rendered page."""
    page = Path(str(build_report(two_nights_src, out=tmp_path / "report.html")))
    text = page.read_text()
    broken = text.replace('<script type="application/json" id="figures">{',
                          '<script type="application/json" id="figures">{"map": 1, "x":{', 1)
    assert broken != text
    page.write_text(broken)
    seen = check_page(CHROMIUM, page)
    assert seen.errors and not seen.page_rendered and not seen.ok
