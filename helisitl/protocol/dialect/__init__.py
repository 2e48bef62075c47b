"""The heli-sitl MAVLink dialect: ``heli.xml`` (which includes common.xml) made into a module.

The module is generated with pymavlink's mavgen on first use, never hand-written, and
regenerated whenever the XML files (or the pymavlink version) change. It goes into
``generated/`` beside this file, or into a per-user cache directory when the package
directory is read-only (an installed wheel). It is byte-compiled on the spot because an
import without a ``.pyc`` costs ~0.3 s and ``PYTHONDONTWRITEBYTECODE`` may be set.

MAVLink 2 must be chosen before ``pymavlink.mavutil`` is first imported (it reads
``MAVLINK20`` at import), so importing this package sets it; import it before anything
that imports mavutil.
"""

import os

os.environ["MAVLINK20"] = "1"

import compileall  # noqa: E402
import contextlib  # noqa: E402
import fcntl  # noqa: E402
import hashlib  # noqa: E402
import importlib.util  # noqa: E402
import io  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

NAME = "heli"
MODULE_NAME = f"pymavlink.dialects.v20.{NAME}"
ID_RANGE = range(52100, 52200)

_HERE = Path(__file__).resolve().parent
_XML_FILES = ("heli.xml", "common.xml", "standard.xml", "minimal.xml")

_module = None


def xml_path() -> Path:
    return _HERE / f"{NAME}.xml"


def _source_hash() -> str:
    """Hash of everything the generated code depends on."""
    import pymavlink

    h = hashlib.sha256()
    h.update(getattr(pymavlink, "__version__", "?").encode())
    for name in _XML_FILES:
        h.update(name.encode())
        h.update((_HERE / name).read_bytes())
    return h.hexdigest()


def _writable_dir(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK)


def _output_dir() -> Path:
    beside = _HERE / "generated"
    if _writable_dir(beside):
        return beside
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "heli-sitl" / "dialect"
    if _writable_dir(cache):
        return cache
    raise OSError(f"no writable directory for the generated dialect (tried {beside} and {cache})")


def _generate(out_dir: Path) -> Path:
    """Generate and byte-compile the module unless an up-to-date one is there."""
    from pymavlink.generator import mavgen, mavparse

    target = out_dir / f"{NAME}.py"
    stamp = out_dir / f"{NAME}.sha256"
    wanted = _source_hash()
    # Several processes of a run may start at once: one generates, the others wait.
    with open(out_dir / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if target.exists() and stamp.exists() and stamp.read_text().strip() == wanted:
            return target
        opts = mavgen.Opts(str(target), wire_protocol=mavparse.PROTOCOL_2_0, language="Python3", validate=True)
        chatter = io.StringIO()  # mavgen prints progress we do not want on a CLI's stdout
        with contextlib.redirect_stdout(chatter):
            ok = mavgen.mavgen(opts, [str(xml_path())])
        if ok is False or not target.exists():
            raise RuntimeError(f"mavgen failed on {xml_path()}:\n{chatter.getvalue()}")
        compileall.compile_file(str(target), quiet=2, force=True)
        stamp.write_text(wanted + "\n")
    return target


def load():
    """The generated dialect module, registered so that mavutil can find it by name."""
    global _module
    if _module is not None:
        return _module
    import pymavlink.dialects.v20 as v20_package

    path = _generate(_output_dir())
    spec = importlib.util.spec_from_file_location(MODULE_NAME, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[MODULE_NAME] = module
    spec.loader.exec_module(module)
    # MAV_IGNORE_CRC in the environment would let corrupted frames through: the receive
    # path promises CRC checking, so it is switched off for this dialect.
    module.MAVLINK_IGNORE_CRC = 0
    setattr(v20_package, NAME, module)
    _module = module
    return module


def new_mav(sysid: int = 1, compid: int = 1):
    """A MAVLink 2 encoder/decoder of this dialect with no transport attached."""
    mod = load()
    return mod.MAVLink(None, srcSystem=sysid, srcComponent=compid, use_native=False)


def mavlink_connection(url: str, **kwargs):
    """``pymavlink.mavutil.mavlink_connection`` speaking this dialect."""
    load()
    from pymavlink import mavutil

    kwargs.setdefault("dialect", NAME)
    return mavutil.mavlink_connection(url, **kwargs)


def message_classes() -> dict:
    """Message name -> generated message class, for every message of the dialect."""
    mod = load()
    return {cls.msgname: cls for cls in mod.mavlink_map.values()}
