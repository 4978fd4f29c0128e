"""Files at the edges: atomic writes and JSON reading, used by every stage that writes.

Every write goes to a temporary file beside its target (``.NAME.XXXX.tmp``) and is renamed over
it, so a killed run never leaves a half-written file; the temporaries of a killed run are removed
by `remove_stale_temporaries`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

log = logging.getLogger("ffls.files")

# ``.STEM.PID-XXXXXXXX.tmp.SUFFIX`` (and ``.STEM.XXXXXXXX.tmp.SUFFIX`` of older versions): the
# writing process's id tells whether the temporary may still be in use.
_TEMPORARY = re.compile(r"^\.(?:.*\.)?(?:(?P<pid>\d+)-)?[A-Za-z0-9_]+\.tmp(?:\.[^.]+)?$")
STALE_AFTER_S = 3600.0
"""A temporary without a living writer, or older than this, is a killed run's leftover."""


def is_temporary(path: str | os.PathLike[str]) -> bool:
    """Whether `path` names a temporary of `atomic_path` (never a finished file)."""
    return _TEMPORARY.match(Path(path).name) is not None


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # another user's process: assume alive
    return True


def remove_stale_temporaries(folder: str | os.PathLike[str]) -> int:
    """Remove, under `folder` (recursively), the temporaries that killed runs left behind.

    A temporary is stale when the process that wrote it is gone, or (when its name carries no
    process id, or the id was reused) when it is older than `STALE_AFTER_S`.  A temporary of a
    run still writing beside us is left alone.  Returns the number removed.
    """
    root = Path(folder)
    if not root.is_dir():
        return 0
    removed = 0
    now = time.time()
    for dirpath, _dirs, names in os.walk(root):
        for name in names:
            m = _TEMPORARY.match(name)
            if m is None:
                continue
            path = Path(dirpath) / name
            try:
                old = now - path.stat().st_mtime > STALE_AFTER_S
                pid = m.group("pid")
                if old or (pid is not None and not _alive(int(pid))):
                    path.unlink()
                    removed += 1
            except OSError:
                continue
    if removed:
        log.info("removed %d temporary file(s) of an interrupted run under %s", removed, root)
    return removed


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it onto `path` when the block succeeds.

    The temporary name keeps the suffix so that writers which look at it (OpenCV) still work.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{target.stem}.{os.getpid()}-", suffix=f".tmp{target.suffix}",
        dir=target.parent,
    )
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp creates 0600; give the final file the permissions a plain open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write bytes to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write UTF-8 text to `path` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def finite_or_none(obj: Any) -> Any:
    """`obj` with every non-finite float (in nested dicts, lists and tuples) replaced by None:
    JSON has no NaN, and a fit that did not converge must not stop a cache being written."""
    import math

    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_none(v) for v in obj]
    return obj


def write_json_atomic(path: str | os.PathLike[str], data: Any) -> None:
    """Write `data` as indented JSON (stable key order as given) atomically."""
    write_text_atomic(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def read_json(path: str | os.PathLike[str]) -> Any:
    """Read a JSON file; a missing or malformed file is an `ImageReadError`-free `FflsError`."""
    from ffls.errors import FflsError

    p = Path(path)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FflsError("file not found", p) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FflsError(f"not valid JSON ({exc})", p) from None


def read_versioned_json(path: str | os.PathLike[str], format_name: str, version: int,
                        error: type | None = None, what: str | None = None) -> dict[str, Any]:
    """Read a versioned ffls JSON document: ``{"format": FORMAT_NAME, "version": V, ...}``.

    The one reader of the contract files' envelope (``lights.json``, response curves,
    ``truth.json``): the file must be JSON, an object whose ``format`` is `format_name`, and its
    ``version`` a whole number from 1 to `version` (the newest this ffls understands).

    Raises
    ------
    `error` (an `FflsError` subclass; default `FflsError`) — one line naming the file.
    """
    from ffls.errors import FflsError

    err = error or FflsError
    what = what or format_name
    p = Path(path)
    try:
        raw = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise err("file not found", p) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise err(f"not valid JSON, so not a valid {what} file ({exc})", p) from None
    if not isinstance(raw, dict) or raw.get("format") != format_name:
        raise err(f"not an {what} file (\"format\" must be \"{format_name}\")", p)
    v = raw.get("version")
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise err(f"bad \"version\" {v!r}", p)
    if v > version:
        raise err(f"version {v} is newer than this ffls understands ({version})", p)
    return raw
