"""Writing files so that a failure never leaves half of one.

Every file calib writes (data, scene files, posteriors, summaries, figures) is written
under a temporary name beside its own and renamed into place: the rename is atomic on
one file system, so a reader sees the old file or the new one, and a full disk, a
permission error or an interrupted run leaves the old file (or none) and no temporary
file behind.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile


class ExistingFilesError(FileExistsError):
    """A write refused because files it would replace exist (`paths`, as given)."""

    def __init__(self, message: str, paths):
        super().__init__(message)
        self.paths = [str(p) for p in paths]


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary name beside `path`; on success rename it to `path`, on failure
    remove it."""
    path = os.fspath(path)
    folder, name = os.path.split(path)
    suffix = os.path.splitext(name)[1]  # writers such as savefig read the format from it
    fd, tmp = tempfile.mkstemp(dir=folder or ".", prefix=f".{name}.", suffix=suffix)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; the result is an ordinary file
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


def replace_atomically(path, text: str) -> None:
    """Write `text` to `path` through `atomic_path`, synced to disk before the rename (a
    failed write raises OSError and leaves `path` as it was)."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def check_room(where: str, folder, needed: int) -> None:
    """Raise an OSError from `where` when `folder` cannot take `needed` bytes: less free
    space on its file system, or a smaller file-size limit (`ulimit -f`), checked before
    a writer (HDF5) that may crash rather than fail cleanly when it runs out."""
    import resource  # POSIX only: the file-size limit

    free = _free_bytes(folder)
    if free is not None and free < needed:
        raise OSError(28, f"{where}: {folder} has {free / 1e6:.3g} MB free, the file needs "
                          f"about {needed / 1e6:.3g} MB")
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY and limit < needed:
        raise OSError(27, f"{where}: the file-size limit (ulimit -f) is {limit / 1e6:.3g} MB, "
                          f"the file needs about {needed / 1e6:.3g} MB")


def _free_bytes(folder) -> int | None:
    try:
        stats = os.statvfs(pathlib.Path(folder))
    except (OSError, AttributeError):
        return None
    return stats.f_bavail * stats.f_frsize
