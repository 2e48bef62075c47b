"""The run's metadata record (``heli-sitl.run``): what the starter passes, plus where the code came from.

Every log says which code flew it: the git revision (``-dirty`` with uncommitted changes), the Python
version and the versions of the packages that shape a run.
"""

import subprocess
import sys
from importlib import metadata as importlib_metadata
from pathlib import Path


def collect_run_metadata(**fields) -> dict[str, str]:
    """Metadata for a run: the caller's fields plus git revision and package versions."""
    out = {k: str(v) for k, v in fields.items()}
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, cwd=Path(__file__).resolve().parent
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
        if rev.returncode == 0:
            out.setdefault("git_revision", rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else ""))
    except (OSError, subprocess.SubprocessError):
        pass
    out.setdefault("python", sys.version.split()[0])
    for package in ("heli-sitl", "pymavlink", "eclipse-zenoh", "mcap", "numpy"):
        try:
            out.setdefault(f"version.{package}", importlib_metadata.version(package))
        except importlib_metadata.PackageNotFoundError:
            pass
    return out
