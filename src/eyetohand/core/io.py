"""Safe file writing: a crash never leaves a half-written file, and a write never
replaces what is not a regular file.

Every file the tools write goes through :func:`atomic_write_bytes`:

- the target must be a regular file or not exist: a folder, a device node
  (``/dev/null``), a FIFO, a socket or a symbolic link is refused, never replaced;
- the data go to a temporary file ``.NAME.PID.RANDOM.tmp`` in the target's folder,
  are flushed and fsynced, then renamed over the target (``os.replace``), and the
  folder is fsynced;
- a new file gets the mode the umask gives (``0666 & ~umask``, as ``open`` does); a
  replaced file keeps its mode (and its owner and group, where the writer may set them);
- a process killed between creating its temporary file and renaming it leaves the
  temporary file behind.  Each write removes the leftovers of earlier writes to the
  same target: those whose writer (the ``PID`` in the name) is no longer running and
  that are older than :data:`STALE_DEAD_SECONDS`, and any older than
  :data:`STALE_SECONDS` (a writer in another PID namespace, or a name without a PID).

:func:`check_output` checks an output path before any work is done: not one of the
inputs, a regular file or nothing, in a folder.
"""

from __future__ import annotations

import math
import os
import re
import secrets
import stat
import time
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from .errors import InputError

#: a leftover temporary file whose writer has exited is removed once it is this old (s)
STALE_DEAD_SECONDS = 60.0
#: any leftover temporary file of a target is removed once it is this old (s)
STALE_SECONDS = 3600.0


def file_kind(mode: int) -> str:
    """What a file of ``st_mode`` ``mode`` is, for messages ("a folder", "a device", ...)."""
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def check_output(path: str | Path, inputs: Iterable[str | Path | None] = ()) -> Path:
    """Check that ``path`` can be written as an output file, before any work is done.

    Raises :class:`InputError` when ``path`` is one of ``inputs`` (the same file, by
    device and inode, whatever the spelling), exists and is not a regular file, or
    sits under something that is not a folder.  Returns ``path`` as a Path.
    """
    path = Path(path)
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        st = None
    except NotADirectoryError:
        st = None
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise InputError(f"{path}: exists and is {file_kind(st.st_mode)}; the output must be a regular file "
                         "(give a new file name)")
    folder = path.parent
    for up in (folder, *folder.parents):          # the nearest existing ancestor must be a folder
        try:
            ust = os.stat(up)
        except (FileNotFoundError, NotADirectoryError):
            continue
        if not stat.S_ISDIR(ust.st_mode):
            raise InputError(f"{path}: {up} is not a folder")
        break
    if st is not None:
        for inp in inputs:
            if inp is None:
                continue
            try:
                ist = os.stat(inp)
            except OSError:
                continue
            if (ist.st_dev, ist.st_ino) == (st.st_dev, st.st_ino):
                raise InputError(f"{path}: is also an input file ({inp}); choose another output file")
    return path


#: largest input file the tools read (pair files, point lists, robot logs, calibration files), bytes
MAX_INPUT_BYTES = 64 * 1024 * 1024


def read_input_bytes(path: str | Path, error: type[Exception] = InputError, what: str = "file",
                     max_bytes: int | None = None) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes`` (default
    :data:`MAX_INPUT_BYTES`), else ``error`` with a one-line message.

    The file type is checked before reading: a folder, a FIFO (which would block until a
    writer comes), a device (``/dev/zero`` never ends) or a socket is refused.  The file is
    opened non-blocking and checked again on the open descriptor, so a name swapped between
    the two checks is caught too.
    """
    path = Path(path)
    limit = MAX_INPUT_BYTES if max_bytes is None else max_bytes
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        raise error(f"{path}: no such file") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{path}: is a folder, not a {what}")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: is {file_kind(st.st_mode)}; only regular files are read")
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{path}: is {file_kind(st.st_mode)}; only regular files are read")
        if st.st_size > limit:
            raise error(f"{path}: is {st.st_size / 2**20:.1f} MiB; a {what} may hold at most "
                        f"{limit / 2**20:.0f} MiB")
        chunks, total = [], 0
        while True:
            b = os.read(fd, min(1 << 20, limit + 1 - total))
            if not b:
                break
            chunks.append(b)
            total += len(b)
            if total > limit:
                raise error(f"{path}: holds more than {limit / 2**20:.0f} MiB; a {what} may hold at most that")
    finally:
        os.close(fd)
    return b"".join(chunks)


def read_input_text(path: str | Path, error: type[Exception] = InputError, what: str = "file",
                    max_bytes: int | None = None) -> str:
    """:func:`read_input_bytes` decoded as UTF-8 (a byte-order mark is dropped); ``error``
    when the bytes are not UTF-8."""
    data = read_input_bytes(path, error, what, max_bytes)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise error(f"{path}: not a text file (line {line} cannot be read as UTF-8)") from None


#: the middle of our temporary files' names: PID.RANDOM (8 hex digits), or tempfile.mkstemp's 8
#: characters (the names earlier versions used); nothing else is ever removed
_TMP_STAMP = re.compile(r"(?:[0-9]+\.[0-9a-f]{8}|[a-z0-9_]{8})")


def _remove_stale(folder: Path, name: str, now: float) -> None:
    """Remove leftover temporary files of earlier writes to ``folder/name`` (see the module doc)."""
    prefix, suffix = f".{name}.", ".tmp"
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return
    for e in entries:
        n = e.name
        if not (n.startswith(prefix) and n.endswith(suffix)) or len(n) <= len(prefix) + len(suffix):
            continue
        if _TMP_STAMP.fullmatch(n[len(prefix):-len(suffix)]) is None:
            continue                       # a name of the user's, not one of ours
        try:
            st = e.stat(follow_symlinks=False)
        except OSError:
            continue
        if not stat.S_ISREG(st.st_mode):
            continue
        age = now - st.st_mtime
        stamp = n[len(prefix):-len(suffix)].split(".")
        dead = False
        if len(stamp) == 2 and stamp[0].isdigit():
            pid = int(stamp[0])
            if pid != os.getpid():
                try:
                    os.kill(pid, 0)
                except ProcessLookupError:
                    dead = True
                except (PermissionError, OverflowError, OSError):
                    pass
        if (dead and age > STALE_DEAD_SECONDS) or age > STALE_SECONDS:
            try:
                os.unlink(os.path.join(folder, n))
            except OSError:
                pass


def atomic_write_bytes(path: str | Path, data: bytes, mode: int | None = None) -> None:
    """Write ``data`` to ``path`` atomically: temp file in the same folder,
    fsync, then ``os.replace``.  An existing file is replaced only on success.

    Parameters
    ----------
    path : str or Path
        A regular file or a new name (anything else is refused with InputError).
    data : bytes
    mode : int, optional
        Permission bits of the file written.  Default: those of the file replaced,
        or ``0666 & ~umask`` for a new file.
    """
    path = check_output(path)
    folder = path.parent if str(path.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    try:
        old = os.stat(path)
        keep, owner = stat.S_IMODE(old.st_mode), (old.st_uid, old.st_gid)
    except FileNotFoundError:
        keep, owner = None, None
    _remove_stale(folder, path.name, time.time())
    for _ in range(100):
        tmp = folder / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
        try:
            # O_EXCL: never follow or reuse a name; 0o666 so that the umask applies as for open()
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
            break
        except FileExistsError:
            continue
        except OSError as exc:
            raise OSError(exc.errno, f"cannot create a file in {folder} ({exc.strerror})", str(path)) from None
    else:  # pragma: no cover
        raise FileExistsError(f"{folder}: cannot create a temporary file")
    try:
        with os.fdopen(fd, "wb") as fh:
            if owner is not None and owner != (os.geteuid(), os.getegid()):
                try:                    # root replacing a user's file: the file stays the user's
                    os.fchown(fh.fileno(), *owner)
                except OSError:
                    pass
            want = mode if mode is not None else keep
            if want is not None:
                os.fchmod(fh.fileno(), want)
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError) and exc.errno is not None:
            raise OSError(exc.errno, f"cannot write ({exc.strerror}); an existing file was left as it was",
                          str(path)) from None
        raise
    try:  # make the rename itself durable
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def jsonable(obj: Any, nonfinite_as_null: bool = False) -> Any:
    """``obj`` with numpy arrays and scalars turned into plain JSON values (lists,
    floats, ints, bools), recursively through dicts, lists and tuples.  With
    ``nonfinite_as_null``, NaN and infinities become ``None`` (JSON ``null``)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v, nonfinite_as_null) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v, nonfinite_as_null) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist(), nonfinite_as_null)
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        obj = obj.item()
    if nonfinite_as_null and isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
