"""What every benchmark prints about where it ran."""

from __future__ import annotations

import os
import platform
import subprocess


def machine() -> str:
    """CPU model, logical CPUs, memory and Python version of this machine."""
    model = "?"
    try:
        with open("/proc/cpuinfo") as f:
            model = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), "?")
    except OSError:
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return f"{model}, {os.cpu_count()} logical CPUs, {mem:.0f} GiB RAM, Python {platform.python_version()}"


def commit() -> str:
    out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    return out or "?"


def emit(lines: list[str], out: "os.PathLike[str] | None") -> None:
    """Print the markdown result and, with ``--out``, write it to that file too."""
    from pathlib import Path

    text = "\n".join(lines) + "\n"
    print(text)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text)
