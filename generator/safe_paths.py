"""Opening files that belong to a folder, and never anything else.

A puzzle folder (or a model's folder, for a glTF's buffers or an OBJ's materials) names other files by
relative paths. Whoever wrote the folder may have put symbolic links or FIFOs there, or names like
``../../etc/passwd``. Every such file is opened here:

- the name must be relative, without ``..``, and its real path (all links followed) must lie inside the
  folder's real path, so a link that leaves the folder is refused while one inside it is fine;
- only a regular file is read: it is opened with ``O_NONBLOCK`` (a FIFO then neither blocks the open
  nor is read; the flag does not change reads of a regular file) and checked with ``fstat`` on the open
  descriptor, so a file swapped for a FIFO between the check and the open is still refused;
- at most ``limit`` bytes are read.

Writes into a folder go through :func:`replace_file`: the data goes to a new temporary file beside the
target that is then renamed over it, so a link at the target's name is replaced, never written through.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

__all__ = ["LeavesFolderError", "NotRegularFileError", "inside", "read_inside", "read_regular", "rename_noreplace", "replace_file"]


class LeavesFolderError(ValueError):
    """The name is absolute, contains ``..``, or leads (through a link) outside the folder."""


class NotRegularFileError(ValueError):
    """The name is a folder, a FIFO, a device or a socket rather than a regular file."""


def inside(folder: str | Path, name: str | Path) -> Path:
    """The path of ``name`` in ``folder``, checked to stay inside it.

    Parameters
    ----------
    folder : str or Path
        The folder the name belongs to.
    name : str or Path
        A relative name such as ``pieces/piece-01.stl``.

    Returns
    -------
    Path
        ``folder / name`` (not resolved, for messages).

    Raises
    ------
    LeavesFolderError
        When the name is absolute, contains ``..``, or its real path (links followed) is outside the real
        path of ``folder``.
    """
    relative = Path(name)
    if relative.is_absolute() or ".." in relative.parts or str(name).strip() == "":
        raise LeavesFolderError(f"{name}: the path leaves the folder")
    root = os.path.realpath(folder)
    real = os.path.realpath(os.path.join(folder, relative))
    if os.path.commonpath([root, real]) != root:
        raise LeavesFolderError(f"{name}: the path leads out of the folder through a link")
    return Path(folder) / relative


def read_inside(folder: str | Path, name: str | Path, limit: int | None = None) -> bytes:
    """The bytes of the regular file ``name`` inside ``folder`` (see :func:`inside`).

    Parameters
    ----------
    folder, name : str or Path
        As for :func:`inside`.
    limit : int, optional
        Refuse a file larger than this many bytes.

    Returns
    -------
    bytes

    Raises
    ------
    LeavesFolderError
        See :func:`inside`.
    NotRegularFileError
        When it is not a regular file (never blocks on a FIFO).
    FileNotFoundError, OSError
        When it cannot be opened or read.
    ValueError
        When it is larger than ``limit``.
    """
    path = inside(folder, name)
    return read_regular(path, limit, root=folder)


def read_regular(path: str | Path, limit: int | None = None, root: str | Path | None = None) -> bytes:
    """The bytes of ``path`` if it is a regular file (never blocks on a FIFO), at most ``limit`` of them.

    With ``root``, the file actually opened must also lie inside ``root`` (checked on the open descriptor
    through ``/proc/self/fd`` where there is one, so a link swapped in after a check does not count).

    Raises
    ------
    NotRegularFileError, LeavesFolderError, ValueError, OSError
        As for :func:`read_inside`.
    """
    descriptor = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    try:
        info = os.fstat(descriptor)
        if not stat.S_ISREG(info.st_mode):
            raise NotRegularFileError(f"{path}: is not a regular file (a folder, a pipe or a device)")
        if limit is not None and info.st_size > limit:
            raise ValueError(f"{path}: is {info.st_size} bytes, above the limit of {limit}")
        if root is not None and os.path.isdir("/proc/self/fd"):
            real_root = os.path.realpath(root)
            opened = os.path.realpath(f"/proc/self/fd/{descriptor}")
            if opened.startswith("/") and os.path.commonpath([real_root, opened]) != real_root:
                raise LeavesFolderError(f"{path}: the path leads out of the folder through a link")
        chunks = []
        left = limit + 1 if limit is not None else None
        while True:
            chunk = os.read(descriptor, 1 << 20 if left is None else min(1 << 20, left))
            if not chunk:
                break
            chunks.append(chunk)
            if left is not None:
                left -= len(chunk)
                if left <= 0:
                    raise ValueError(f"{path}: is larger than the limit of {limit} bytes")
        return b"".join(chunks)
    finally:
        os.close(descriptor)


def replace_file(path: str | Path, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` by renaming a new file over it (a link there is replaced, not followed).

    Parameters
    ----------
    path : str or Path
        The file to (re)write; its folder must exist.
    data : bytes or str
        The content (str is written as UTF-8).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OSError
        When the file cannot be written; the temporary file is removed.
    """
    path = Path(path)
    payload = data.encode("utf-8") if isinstance(data, str) else data
    descriptor, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(descriptor, "wb") as handle:
            handle.write(payload)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)  # mkstemp makes it private; an output file should not be
        os.replace(temporary, path)
    except BaseException:
        try:
            os.unlink(temporary)
        except OSError:
            pass
        raise
    return path


# ------------------------------------------------------------------------------------------- renaming

_RENAME_NOREPLACE = 1
_AT_FDCWD = -100


def _renameat2():
    """libc's ``renameat2`` (Linux 3.15+, glibc 2.28+), or None."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        function = libc.renameat2
    except (OSError, AttributeError, ImportError):
        return None
    function.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    function.restype = ctypes.c_int
    return function


def rename_noreplace(source: str | Path, target: str | Path) -> None:
    """Rename ``source`` to ``target``, failing if anything exists at ``target`` (file, link or folder).

    Uses ``renameat2(RENAME_NOREPLACE)``, which checks and renames in one step. Where that is missing
    (another system, or a file system without it), a folder ``source`` is renamed onto an empty folder
    made at ``target`` with ``os.mkdir`` (which fails if ``target`` exists); renaming a folder onto a
    folder that has meanwhile received a file fails too, so nothing is ever replaced.

    Raises
    ------
    FileExistsError
        When ``target`` exists.
    OSError
        For any other failure.
    """
    import errno

    source, target = os.fsencode(source), os.fsencode(target)
    function = _renameat2()
    if function is not None:
        import ctypes

        if function(_AT_FDCWD, source, _AT_FDCWD, target, _RENAME_NOREPLACE) == 0:
            return
        code = ctypes.get_errno()
        if code == errno.EEXIST:
            raise FileExistsError(code, os.strerror(code), os.fsdecode(target))
        if code not in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
            raise OSError(code, os.strerror(code), os.fsdecode(target))
    if not os.path.isdir(source) or os.path.islink(source):
        if os.path.lexists(target):
            raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), os.fsdecode(target))
        os.link(source, target)  # fails if target exists
        os.unlink(source)
        return
    os.mkdir(target)  # the claim: fails with FileExistsError if anything is there
    try:
        os.rename(source, target)  # onto our empty folder; fails (ENOTEMPTY) if a file appeared in it
    except OSError as exc:
        try:
            os.rmdir(target)
        except OSError:
            pass
        if exc.errno in (errno.ENOTEMPTY, errno.EEXIST):
            raise FileExistsError(exc.errno, os.strerror(exc.errno), os.fsdecode(target)) from exc
        raise
