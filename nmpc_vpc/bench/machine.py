"""What every benchmark result records: CPU, OS, Python and package versions."""

from __future__ import annotations

import os
import platform
import sys
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from typing import Any

PACKAGES = ("nmpc-vpc", "numpy", "scipy", "casadi", "qpsolvers", "osqp", "clarabel",
            "proxsuite", "daqp", "numba", "matplotlib")


def cpu_model() -> str:
    """CPU model name (from /proc/cpuinfo on Linux, platform elsewhere)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def package_versions(names: tuple[str, ...] = PACKAGES) -> dict[str, str | None]:
    """Installed versions of ``names`` (None where not installed)."""
    out: dict[str, str | None] = {}
    for name in names:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def machine_info() -> dict[str, Any]:
    """A record of where and when a benchmark ran."""
    return {
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "os": f"{platform.system()} {platform.release()}",
        "python": sys.version.split()[0],
        "host": platform.node(),
        "packages": package_versions(),
    }


def machine_markdown(info: dict[str, Any]) -> str:
    """The machine record as a Markdown table."""
    rows = [("Date", info["date"]), ("CPU", f"{info['cpu']} ({info['cores']} cores)"),
            ("OS", info["os"]), ("Python", info["python"])]
    rows += [(k, v or "not installed") for k, v in info["packages"].items()]
    return "\n".join(["| | |", "|---|---|", *(f"| {k} | {v} |" for k, v in rows)])
