"""Atomic writes under the output folder: files and whole folders written under fresh
temporary names and renamed into place, the per-folder lock, the cleanup of what killed
runs left behind, and the check that every write lands under ``--out``."""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

from ..errors import PipelineError

#: Temporary and replaced names of this module's writes: ``.<name>.tmp-<pid>-<random>`` and
#: ``.<name>.old-<pid>-<random>``. Under the output folder's lock any such entry is left
#: over from a run that was killed, and is removed.
SCRATCH = re.compile(r"\.(.+)\.(tmp|old)-\d+(-.*)?")
LOCK_NAME = ".lock"


def inside(base: Path, path: Path) -> Path:
    """``path``, resolved, after checking that it lies under ``base`` (resolved): a name
    or a planted symlink must never send a write elsewhere."""
    b, p = base.resolve(), path.resolve()
    if p != b and b not in p.parents:
        raise PipelineError(f"refusing to write to {path}: it resolves to {p}, outside {b}",
                            where=str(base))
    return p


def _file_in_the_way(path: Path) -> Path | None:
    """The first of ``path`` and its parents that exists and is not a folder, or None."""
    for p in [*reversed(path.parents), path]:
        if p.exists() and not p.is_dir():
            return p
    return None


def os_error(err: OSError, what: str) -> PipelineError:
    where = err.filename if err.filename is not None else what
    # a file where a folder goes (--out itself, OUT/<map> or a stage's folder)
    if isinstance(err, FileExistsError | NotADirectoryError | IsADirectoryError):
        blocking = _file_in_the_way(Path(where))
        if blocking is not None:
            return PipelineError(f"cannot write the artifacts: {blocking} is a file, and it "
                                 "must be a folder (move it, or choose another --out)",
                                 where=str(where))
    return PipelineError(f"cannot write the artifacts: {err.strerror or err}", where=str(where))


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_file_atomic(path: Path, data: bytes) -> None:
    """Write one file under a fresh temporary name (created exclusively: a planted file or
    symlink is never followed), then rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.tmp-{os.getpid()}-")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_atomic(folder: Path, files: dict[str, bytes]) -> None:
    """Write ``files`` into ``folder`` as one unit: a fresh temporary sibling (created
    exclusively) is filled, then renamed into place; the folder it replaces is renamed
    away first and removed after."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    pid = os.getpid()
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.tmp-{pid}-"))
    try:
        os.chmod(tmp, 0o777 & ~_umask())
        for name, data in files.items():
            with open(tmp / name, "xb") as f:
                f.write(data)
        if folder.is_symlink() or folder.exists():
            old = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.old-{pid}-"))
            os.rename(folder, old)  # replaces the empty placeholder
            os.rename(tmp, folder)
            if old.is_symlink():
                old.unlink()
            else:
                shutil.rmtree(old)
        else:
            os.rename(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def remove_scratch(root: Path) -> list[str]:
    """Remove temporary and replaced entries left by killed runs (call under the lock)."""
    removed = []
    with contextlib.suppress(OSError):
        for entry in root.iterdir():
            if SCRATCH.fullmatch(entry.name):
                if entry.is_dir() and not entry.is_symlink():
                    shutil.rmtree(entry, ignore_errors=True)
                else:
                    with contextlib.suppress(OSError):
                        entry.unlink()
                removed.append(entry.name)
    return removed


@contextlib.contextmanager
def locked(root: Path, echo: Callable[[str], None] | None = None):
    """Hold ``root/.lock`` (fcntl.flock, exclusive) while writing under ``root``: a second
    run on the same output folder waits for the first. Leftovers of killed runs are
    removed once the lock is held."""
    try:
        root.mkdir(parents=True, exist_ok=True)
        fd = os.open(root / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC,
                     0o644)
    except OSError as err:
        raise os_error(err, str(root)) from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if echo is not None:
                echo(f"waiting: another polyplan run is writing {root}/")
            fcntl.flock(fd, fcntl.LOCK_EX)
        remove_scratch(root)
        yield
    finally:
        os.close(fd)
