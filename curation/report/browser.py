"""Headless Chromium on a report page: its rendered DOM (what a test checks) and screenshots.

The page marks every section ``data-rendered="1"`` once all its plots are drawn and collects any
script error or ``console.error`` into ``#js-errors``; :func:`check_page` reads both back from the
DOM Chromium dumps, with the console messages Chromium logs.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

#: executables tried in order (``CURATION_CHROMIUM`` first when set)
CHROMIUM_NAMES: tuple[str, ...] = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
#: flags for a headless run as root in a container: software WebGL for the map's scattergl
_FLAGS: tuple[str, ...] = ("--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
                           "--hide-scrollbars", "--no-first-run", "--disable-dev-shm-usage")


def find_chromium() -> str | None:
    """The Chromium executable to use, or None when none is installed."""
    env = os.environ.get("CURATION_CHROMIUM")
    if env:
        return shutil.which(env) or (env if Path(env).is_file() else None)
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass
class PageCheck:
    """What Chromium saw on the page."""

    sections: dict[str, bool]  # section id → rendered
    page_rendered: bool
    plots: int  # div.plot elements of the page's sections
    plots_drawn: int  # of them, holding a drawn Plotly figure
    errors: list[str] = field(default_factory=list)  # #js-errors and console errors Chromium logged

    @property
    def ok(self) -> bool:
        return self.page_rendered and all(self.sections.values()) and not self.errors


def dump_dom(chromium: str, page: Path, budget_ms: int = 20_000, timeout_s: float = 180,
             width: int = 1400, height: int = 1000) -> tuple[str, str]:
    """(DOM after the page's scripts ran, Chromium's log) of ``page`` in a ``width`` × ``height`` window."""
    proc = subprocess.run([chromium, *_FLAGS, "--enable-logging=stderr", "--v=0", f"--window-size={width},{height}",
                           f"--virtual-time-budget={budget_ms}", "--dump-dom", page.resolve().as_uri()],
                          capture_output=True, text=True, timeout=timeout_s, check=False)
    if proc.returncode != 0 or "<html" not in proc.stdout:
        raise RuntimeError(f"chromium could not load {page} (exit {proc.returncode}): {proc.stderr[-2000:]}")
    return proc.stdout, proc.stderr


_SECTION = re.compile(r"<section\b[^>]*\bid=\"([^\"]+)\"[^>]*>")
_DIV_CLASS = re.compile(r"<div\b[^>]*\bclass=\"([^\"]*)\"")
#: the classes of the divs the page draws a figure into
_PLOT_CLASSES = frozenset({"plot", "plot-futures", "plot-sizes"})
_CONSOLE = re.compile(r":(?:ERROR|WARNING):CONSOLE[^\]]*\]\s*(.*)")


def check_page(chromium: str, page: Path) -> PageCheck:
    """Load ``page`` in headless Chromium and report which sections rendered and any errors."""
    dom, log = dump_dom(chromium, page)
    sections = {m.group(1): 'data-rendered="1"' in m.group(0) for m in _SECTION.finditer(dom)}
    body = re.search(r"<body\b[^>]*>", dom)
    errors_box = re.search(r"<div id=\"js-errors\"[^>]*>(.*?)</div>", dom, re.DOTALL)
    errors = [e for e in (errors_box.group(1).strip().splitlines() if errors_box else []) if e.strip()]
    errors += [m.group(1) for m in _CONSOLE.finditer(log)]
    classes = [set(m.group(1).split()) for m in _DIV_CLASS.finditer(dom)]
    targets = [c for c in classes if c & _PLOT_CLASSES]
    plots, drawn = len(targets), sum("js-plotly-plot" in c for c in targets)
    return PageCheck(sections=sections, page_rendered=bool(body and 'data-rendered="1"' in body.group(0)),
                     plots=plots, plots_drawn=drawn, errors=errors)


def screenshot(chromium: str, page: Path, out: Path, anchor: str | None = None, width: int = 1400,
               height: int = 1000, budget_ms: int = 20_000, timeout_s: float = 180) -> Path:
    """A PNG of ``page`` (scrolled to ``#anchor`` when given) at ``width`` × ``height`` pixels."""
    url = page.resolve().as_uri() + (f"#{anchor}" if anchor else "")
    out.parent.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run([chromium, *_FLAGS, f"--window-size={width},{height}", f"--virtual-time-budget={budget_ms}",
                           f"--screenshot={out.resolve()}", url], capture_output=True, text=True,
                          timeout=timeout_s, check=False)
    if proc.returncode != 0 or not out.is_file():
        raise RuntimeError(f"chromium could not screenshot {url} (exit {proc.returncode}): {proc.stderr[-2000:]}")
    return out
