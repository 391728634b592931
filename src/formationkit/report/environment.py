"""What a results folder was made with: package versions, the machine, when and how long.

``formationkit reproduce`` writes it to ``manifest.json`` at the top of the folder;
the report shows it, or the report's own environment when the folder has none.
"""

from __future__ import annotations

import json
import os
import platform
import sys
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

from formationkit.atomic import write_text

MANIFEST = "manifest.json"
PACKAGES = (
    "formationkit",
    "jax",
    "jaxlib",
    "equinox",
    "diffrax",
    "numpy",
    "scipy",
    "networkx",
    "xarray",
    "pydantic",
    "matplotlib",
    "jinja2",
)
"""The distributions whose versions a report names (formationkit and its main dependencies)."""


def versions() -> dict[str, str]:
    """Installed version of each of :data:`PACKAGES` (``"not installed"`` if absent)."""
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def machine() -> dict[str, str]:
    """This machine: processor, cores, memory and operating system, as text."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    out = {"processor": cpu, "cores": str(os.cpu_count() or 1), "system": platform.platform()}
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
        out["memory"] = f"{pages * size / 2**30:.1f} GiB"
    except (ValueError, OSError, AttributeError):
        pass
    return out


def machine_line(packages: tuple[str, ...] = ()) -> str:
    """One line naming this machine and the versions of Python and ``packages`` (benchmarks)."""
    m = machine()
    try:
        cores = len(os.sched_getaffinity(0))  # the cores this process may use (Linux)
    except AttributeError:  # a platform without CPU affinity
        cores = m["cores"]
    parts = [f"{m['processor']}, {cores} cores available, {m.get('memory', 'memory unknown')}"]
    parts += [m["system"], f"Python {platform.python_version()}"]
    for name in packages:
        try:
            parts.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            parts.append(f"{name} not installed")
    return "; ".join(parts)


def environment(seconds: float | None = None) -> dict:
    """Versions, machine, the current UTC time and ``seconds`` (the whole run's wall time)."""
    return {
        "versions": versions(),
        "machine": machine(),
        "written": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "seconds": seconds,
        "command": " ".join(Path(a).name if i == 0 else a for i, a in enumerate(sys.argv)),
    }


def write_manifest(results: str | Path, seconds: float | None) -> Path:
    """Write ``results/manifest.json`` (:func:`environment`) atomically."""
    return write_text(Path(results) / MANIFEST, json.dumps(environment(seconds), indent=1))


def read_manifest(results: str | Path) -> tuple[dict, bool]:
    """``(environment, recorded)``: the folder's manifest, or this process's environment."""
    path = Path(results) / MANIFEST
    if path.is_file():
        try:
            return json.loads(path.read_text(encoding="utf-8")), True
        except ValueError:
            pass
    return environment(), False
