"""The names of a split log's parts (:mod:`helisitl.logs.parts`): where a set's folder and parts are, and which
files a log given by its folder or its first part is. Pure path functions, below both the reader and the
writer, so that the reader need not import the writer's module.
"""

from __future__ import annotations

import re
from pathlib import Path

PART_DIGITS = 3
_PART = re.compile(r"^(?P<stem>.+)\.(?P<index>\d{3,})\.mcap$")


def set_folder(log: Path) -> Path:
    """The folder of the split log ``log`` (``x/run.mcap`` -> ``x/run``)."""
    log = Path(log)
    return log.with_suffix("") if log.suffix == ".mcap" else log.with_name(log.name + ".parts")


def part_path(log: Path, index: int) -> Path:
    """Part ``index`` of the split log ``log``: ``x/run.mcap`` -> ``x/run/run.000.mcap``."""
    folder = set_folder(log)
    return folder / f"{folder.name}.{index:0{PART_DIGITS}d}.mcap"


def parts_of(path) -> list[Path]:
    """The files of the log ``path``: a set's parts in order given its folder or its first part; ``[path]`` for
    any other file (a later part alone reads as itself)."""
    path = Path(path)
    if path.is_dir():
        found = sorted(((int(m["index"]), p) for p in path.iterdir() if (m := _PART.match(p.name))), key=lambda x: x[0])
        return [p for _i, p in found] or [path]
    m = _PART.match(path.name)
    if m is None or int(m["index"]) != 0 or not path.parent.is_dir():
        return [path]
    stem = m["stem"]
    found = sorted((int(mm["index"]), p) for p in path.parent.iterdir()
                   if (mm := _PART.match(p.name)) and mm["stem"] == stem)  # fmt: skip
    return [p for _i, p in found] or [path]
