"""Safe writes on disk: write-then-rename, ownership markers, file locks and content digests.

* A later run never mistakes a half-written file or folder for a whole one: files are written
  to a temporary name and renamed, folders are built under ``.<name>.partial-<pid>``.
* A folder this project did not create is never deleted or replaced: every folder we build
  carries :data:`OWNER_MARKER` (naming its kind: dataset, latents, run), and
  :func:`check_replaceable` refuses anything else.
* Generation and encoding hold an advisory lock (:func:`folder_lock`), so concurrent runs on one
  ``data.dir`` cannot interleave.
* :func:`content_digest` records per-file sizes plus a hash of sampled blocks, cheap enough for
  hundreds of GB, checked by :func:`verify_digest` on every open.
"""
from __future__ import annotations

import fcntl
import fnmatch
import hashlib
import json
import logging
import math
import os
import shutil
import socket
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from dinowm_rl.errors import DataError

log = logging.getLogger(__name__)

COMPLETE_MARKER = "COMPLETE.json"
OWNER_MARKER = ".dinowm-rl.json"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _named(folder: Path) -> Path:
    """``folder`` as an absolute, normalised path, so that ``.`` or ``a/..`` have a name to put
    siblings (locks, staging folders) beside."""
    return Path(os.path.abspath(folder))


def publish(tmp: Path, final: Path) -> None:
    """Rename ``tmp`` onto ``final`` with the usual file mode (some writers create files as 0600)."""
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, final)


def _strict_json(value):
    """NaN and infinities (not JSON) become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict_json(v) for v in value]
    return value


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` to a temporary sibling, then rename it onto ``path``: never half-written."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    publish(tmp, path)


def write_json_atomic(path: Path, payload: dict) -> None:
    """``payload`` as strict JSON (NaN becomes null), written atomically."""
    write_text_atomic(path, json.dumps(_strict_json(payload), indent=2, sort_keys=True, allow_nan=False))


# -- ownership ----------------------------------------------------------------------------------
def owner_kind(folder: Path) -> str | None:
    """The kind recorded in ``folder``'s ownership marker, or None if we did not create it."""
    try:
        return json.loads((Path(folder) / OWNER_MARKER).read_text()).get("kind")
    except (OSError, ValueError, AttributeError):
        return None


def mark_owned(folder: Path, kind: str) -> None:
    write_json_atomic(Path(folder) / OWNER_MARKER, {"kind": kind, "created_by": "dinowm-rl"})


def check_replaceable(folder: Path, kind: str, key: str, ignore: tuple[str, ...] = ()) -> None:
    """Raise unless ``folder`` is absent, empty (but for names matching an ``ignore`` pattern), or ours of ``kind``.

    ``key`` is the config key that chose the folder, named in the error.
    """
    folder = Path(folder)
    if not folder.exists():
        return
    if not folder.is_dir():
        raise DataError(f"{key}={str(folder)!r} is a file, not a folder; choose another `{key}`.")
    if owner_kind(folder) == kind:
        return
    # another process of ours (a torchrun rank) may be writing the marker right now: its temp file is ours
    ignore = (*ignore, f".{OWNER_MARKER}.tmp-*")
    foreign = sorted(p.name for p in folder.iterdir() if not any(fnmatch.fnmatch(p.name, pat) for pat in ignore))
    if foreign and owner_kind(folder) != kind:  # read again: that rank may have published it since the first read
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise DataError(
            f"{key}={str(folder)!r} already holds files that dinowm-rl did not write ({shown}); "
            f"refusing to write into or replace it. Choose a new or empty folder for `{key}`."
        )


# -- staged folders -----------------------------------------------------------------------------
@contextmanager
def staged_directory(final: Path, kind: str, key: str) -> Iterator[Path]:
    """Yield a temporary sibling folder; on success rename it to ``final``, on error delete it.

    ``final`` may only be replaced if it is absent, empty or one of our folders of ``kind``.
    """
    final = _named(final)
    check_replaceable(final, kind, key)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise DataError(f"cannot create {str(final.parent)!r} for `{key}` ({err.strerror}); choose another `{key}`.") from None
    _remove_abandoned_partials(final)
    tmp = final.with_name(f".{final.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    mark_owned(tmp, kind)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    check_replaceable(final, kind, key)
    # A folder cannot be renamed onto a non-empty one: move the old one aside (under a name of
    # ours), move the new one in, then delete the old. A kill in between leaves the old folder
    # under `.<name>.replaced-<pid>`, which the next run moves back (see _remove_abandoned_partials).
    aside = final.with_name(f".{final.name}.replaced-{os.getpid()}")
    if final.exists():
        os.replace(final, aside)
    os.replace(tmp, final)
    shutil.rmtree(aside, ignore_errors=True)


def _left_by_dead_process(path: Path) -> bool:
    """Whether ``path`` (named ``...-<pid>``) was left by a process that no longer runs (or by this one)."""
    try:
        pid = int(path.name.rsplit("-", 1)[1])
        if pid != os.getpid():
            os.kill(pid, 0)  # raises if no such process
            return False
        return True
    except (ValueError, ProcessLookupError):
        return True
    except PermissionError:  # another user's live process
        return False


def _remove_abandoned_partials(final: Path) -> None:
    """Undo what killed runs left: an old folder moved aside but not replaced goes back to
    ``final``; staging folders (ours, or empty) of processes that no longer exist are deleted."""
    for aside in final.parent.glob(f".{final.name}.replaced-*"):
        if not _left_by_dead_process(aside) or owner_kind(aside) is None:
            continue
        if not final.exists():
            os.replace(aside, final)  # the replacement never arrived: keep the old version
        else:
            shutil.rmtree(aside, ignore_errors=True)  # the replacement arrived: the old one is garbage
    for stale in final.parent.glob(f".{final.name}.partial-*"):
        if _left_by_dead_process(stale) and (owner_kind(stale) is not None or not any(stale.iterdir())):
            shutil.rmtree(stale, ignore_errors=True)


def read_complete_marker(folder: Path) -> dict | None:
    """The metadata written last into a finished folder, or None if the folder is not finished."""
    marker = Path(folder) / COMPLETE_MARKER
    if not marker.is_file():
        return None
    try:
        return json.loads(marker.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None


# -- locks --------------------------------------------------------------------------------------
@contextmanager
def folder_lock(folder: Path, what: str, timeout_s: float | None = None) -> Iterator[None]:
    """Hold an advisory lock on ``<folder>.lock`` (beside ``folder``, which may not exist yet).

    A second holder waits, logging who holds the lock; with ``timeout_s`` it gives up with a
    :class:`DataError` naming the holder. The lock dies with its process (kill -9 included).
    """
    folder = _named(folder)
    lock_path = folder.with_name(f".{folder.name}.lock")
    try:
        lock_path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(lock_path, "a+")
    except OSError as err:
        raise DataError(f"cannot create the lock file {str(lock_path)!r} ({err.strerror}); choose a writable folder.") from None
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            log.warning("waiting for %s: %s holds the lock %s", what, holder, lock_path)
            deadline = None if timeout_s is None else time.monotonic() + timeout_s
            while True:
                try:
                    fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if deadline is not None and time.monotonic() > deadline:
                        raise DataError(
                            f"{str(folder)!r} is locked by {holder} ({what}); wait for that run to finish "
                            f"or remove it, then retry."
                        ) from None
                    time.sleep(0.2)
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()} on {socket.gethostname()}")
        handle.flush()
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


# -- digests ------------------------------------------------------------------------------------
SAMPLED_BLOCKS = 16
BLOCK = 1 << 16


def file_fingerprint(path: Path) -> dict:
    """Size plus sha256 of the first, last and 16 evenly spaced 64 KiB blocks (whole file if small)."""
    path = Path(path)
    size = path.stat().st_size
    h = hashlib.sha256()
    with open(path, "rb") as f:
        if size <= (SAMPLED_BLOCKS + 2) * BLOCK:
            h.update(f.read())
        else:
            offsets = [0, size - BLOCK] + [(size - BLOCK) * i // (SAMPLED_BLOCKS + 1) for i in range(1, SAMPLED_BLOCKS + 1)]
            for offset in sorted(offsets):
                f.seek(offset)
                h.update(f.read(BLOCK))
    return {"size": size, "sha256_sampled": h.hexdigest()[:16]}


def content_digest(folder: Path, names: list[str]) -> dict:
    """``{file name: fingerprint}`` for ``names`` inside ``folder``."""
    return {name: file_fingerprint(Path(folder) / name) for name in sorted(names)}


def verify_digest(folder: Path, digest: dict, what: str) -> None:
    """Raise a :class:`DataError` naming the first file that is missing, resized or changed."""
    folder = Path(folder)
    for name, expected in digest.items():
        path = folder / name
        fix = f"delete {str(folder)!r} and run again with the `{what}` stage to rebuild it."
        if not path.is_file():
            raise DataError(f"{what} file {str(path)!r} is missing; {fix}")
        size = path.stat().st_size
        if size != expected["size"]:
            raise DataError(
                f"{what} file {str(path)!r} has {size} bytes, its metadata says {expected['size']} "
                f"(truncated or overwritten); {fix}"
            )
        if file_fingerprint(path) != expected:
            raise DataError(f"{what} file {str(path)!r} does not match its recorded content digest (changed on disk); {fix}")


def digest_id(digest: dict) -> str:
    """A short stable id of a content digest (used to tie latents to their dataset)."""
    return hashlib.sha256(json.dumps(digest, sort_keys=True).encode()).hexdigest()[:12]
