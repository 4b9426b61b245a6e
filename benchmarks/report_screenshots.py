"""Screenshots of the report (docs/img/report_*.png) on the demo lake after two nights with labels.

    python benchmarks/report_screenshots.py                  # -> docs/img/report_<section>.png
    python benchmarks/report_screenshots.py --epochs 0       # without the retraining runs

The lake (``.bench/report-demo-lake``, reused when present) is the demo's fleet (8 vehicles, the
demo's budget 1000, α 0.5, β 0.4): night 1, its selection labeled, a retraining run; night 2, the
same. Headless Chromium renders the page once at full height; each section is cropped from it
where the page says the section lies (``data-top`` / ``data-height``, set once everything is drawn).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from PIL import Image

from curation import runtime
from curation.nightly import NightlyConfig
from curation.nightly.config import SelectSection
from curation.report import build_report
from curation.report.browser import check_page, dump_dom, find_chromium, screenshot
from curation.report.demo import two_nights

#: the sections shot, and the file each goes to
SHOTS: dict[str, str] = {"summary": "report_summary.png", "map": "report_map.png", "clusters": "report_clusters.png",
                         "selection": "report_selection.png", "nights": "report_nights.png",
                         "metrics": "report_metrics.png", "health": "report_health.png"}
WIDTH = 1400


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", type=Path, default=Path(".bench"))
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    ap.add_argument("--epochs", type=int, default=8, help="epochs of each retraining run (0: none)")
    args = ap.parse_args()
    runtime.reexec_with_tuned_allocator()
    chromium = find_chromium()
    if chromium is None:
        raise SystemExit("no headless Chromium: apt-get install chromium (or set CURATION_CHROMIUM)")
    lake = args.dir / "report-demo-lake"
    two_nights(lake, rows=None, vehicles=8, seed=0, retrain_epochs=args.epochs,
               config=NightlyConfig(select=SelectSection(budget=1000, alpha=0.5, beta=0.4)))
    page = Path(str(build_report(lake, out=lake / "reports" / "screenshots" / "report.html")))
    seen = check_page(chromium, page)
    if not seen.ok:
        raise SystemExit(f"the page did not render cleanly: {seen}")
    dom, _ = dump_dom(chromium, page, width=WIDTH)  # the width the sections are laid out at
    height = int(re.search(r"<body[^>]*data-height=\"(\d+)\"", dom).group(1))
    where = {m.group(1): (int(m.group(2)), int(m.group(3))) for m in re.finditer(
        r"<section id=\"([^\"]+)\"[^>]*data-top=\"(\d+)\" data-height=\"(\d+)\"", dom)}
    full = screenshot(chromium, page, page.with_name("full.png"), width=WIDTH, height=height + 20)
    with Image.open(full) as img:
        for sid, name in SHOTS.items():
            top, h = where[sid]
            img.crop((0, max(0, top - 8), WIDTH, min(img.height, top + h + 8))).save(args.out / name, optimize=True)
            print(args.out / name)


if __name__ == "__main__":
    main()
