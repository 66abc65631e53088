"""The output folders and files of the commands: folders made before any work starts, held by one writer at a time,
files written atomically.

A file is written to a temporary file ``.<name>.<pid>.tmp`` in the same folder, flushed and ``fsync``-ed, then
renamed over the target with ``os.replace`` (atomic on POSIX), and the folder is ``fsync``-ed: a kill at any moment
leaves either the previous file or the new one, never a part of one. The temporary files that killed writers left
are deleted at the next write into their folder.
"""

from __future__ import annotations

import os
import socket
import sys
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext, redirect_stdout
from pathlib import Path
from typing import BinaryIO

import numpy as np
from PIL import Image

from filterkit.errors import FilterkitError

#: A temporary file untouched for this long is stale even if a process of its writer's ID is alive: the ID may be
#: another process's now (a restarted machine or container), and a writer at work touches its file continuously.
STALE_AFTER_S = 3600.0
#: The file in a training output folder whose lock its writer holds.
LOCK_NAME = ".writer.lock"


def plugin_prints_to_stderr(active: bool = True) -> AbstractContextManager:
    """While active, what is printed to Python's stdout (a plugin's prints when it is imported or built) goes to
    stderr, so that a command's stdout is its JSON or YAML alone; output of C code to the process's stdout is not
    caught."""
    return redirect_stdout(sys.stderr) if active else nullcontext()


def output_folder(path: str | Path, what: str, create: bool = True) -> Path:
    """Creates the folder ``path`` (and its parents) if missing and returns it.

    Args:
        path: the folder.
        what: how the caller names it in messages, e.g. ``--out``.
        create: False to check only that it is or can be a folder (for a command that checks its arguments before
            it writes anything).

    Raises:
        FilterkitError: ``path`` (or a parent) is a file, or the folder cannot be created.
    """
    path = Path(path)
    if not create:
        existing = next(p for p in (path, *path.parents) if p.exists())  # the root exists
        if not existing.is_dir():
            raise FilterkitError(f"{what} {path}: exists and is not a folder")
        return path
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise FilterkitError(f"{what} {path}: exists and is not a folder") from None
    except OSError as exc:
        raise FilterkitError(f"{what} {path}: cannot be created ({exc.strerror})") from None
    return path


def hold_folder(folder: Path, processes: list[tuple[int, str]] | None = None) -> AbstractContextManager:
    """Takes the folder's writer lock, an exclusive POSIX record lock (``lockf``) on ``folder/.writer.lock``, for as
    long as the returned file stays open: a second run that would train into the same folder (a resume started while
    a killed launcher's workers still run, the same command in two shells) is refused instead of writing checkpoints
    beside the first. The operating system releases the lock when its process ends in any way, SIGKILL included, and
    a record lock is not inherited by the processes it forks (DataLoader workers), so a killed run leaves no lock
    held. Where the platform (not POSIX) or the file system cannot lock, nothing is held and the run goes on.

    Args:
        folder: the output folder.
        processes: ``(pid, host)`` of every process of the run, rank by rank (a ``torchrun`` job's), written into the
            file for the message of a run refused; None: this process alone.

    Raises:
        FilterkitError: another process holds the lock (the message names the processes of its run, as it wrote
            them into the file), or the lock file cannot be opened.
    """
    try:
        import fcntl
    except ImportError:
        return nullcontext()
    path = folder / LOCK_NAME
    try:
        handle = open(path, "a+")  # held open while the run writes: the lock lasts as long as the file
    except OSError as exc:
        raise FilterkitError(f"cannot open the output folder's lock file {path}: {exc}") from None
    try:
        fcntl.lockf(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except (BlockingIOError, PermissionError):  # EAGAIN or EACCES: held by another process
        handle.seek(0)
        holder = handle.read().strip() or "a process"
        handle.close()
        raise FilterkitError(f"{folder} is being written by another run ({holder}): stop it first (under torchrun "
                             "every one of its worker processes, which a killed launcher leaves running) or choose "
                             "another --output") from None
    except OSError as exc:  # ENOLCK, ENOSYS, EOPNOTSUPP: a file system without locks
        handle.close()
        print(f"note: {folder} cannot be locked ({exc}), so nothing keeps a second run from writing into it",
              file=sys.stderr)
        return nullcontext()
    processes = processes or [(os.getpid(), socket.gethostname())]
    handle.truncate(0)
    if len(processes) == 1:
        handle.write(f"process {processes[0][0]} on {processes[0][1]}\n")
    else:
        handle.write(f"the {len(processes)} processes of a torchrun job: "
                     + ", ".join(f"{pid} on {host} (rank {rank})" for rank, (pid, host) in enumerate(processes)) + "\n")
    handle.flush()
    return handle


def _fsync_dir(folder: Path) -> None:
    if sys.platform == "win32":
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _writer_alive(pid: int) -> bool:
    """Whether process ``pid`` may still be writing: another live process (this one writes one file at a time, so
    a temporary file of its own ID that it is not writing now is a killed predecessor's)."""
    if sys.platform == "win32":  # os.kill there terminates the process: keep every file
        return True
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # a process of another user
        return True
    return True


def remove_stale_temporaries(folder: Path) -> None:
    """Deletes the temporary files (``.<name>.<pid>.tmp``) that writers killed mid-write left in ``folder``: those
    whose writer's process is gone, and those untouched for :data:`STALE_AFTER_S` seconds."""
    now = time.time()
    for tmp in folder.glob(".*.tmp"):
        pid = tmp.name[:-len(".tmp")].rpartition(".")[2]
        if not pid.isdigit():
            continue
        try:
            idle = now - tmp.stat().st_mtime
        except FileNotFoundError:  # its writer renamed it meanwhile
            continue
        if idle > STALE_AFTER_S or not _writer_alive(int(pid)):
            tmp.unlink(missing_ok=True)


def write_atomic(path: Path, write: Callable[[BinaryIO], object]) -> Path:
    """Writes a file atomically (the module's docstring): ``write(file)`` into a temporary file beside ``path``,
    first deleting what killed writers left in the folder (:func:`remove_stale_temporaries`). A reader sees the old
    file or the new one, never a part."""
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path.parent)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    _fsync_dir(path.parent)
    return path


def write_text_atomic(path: Path, text: str) -> Path:
    """Writes ``text`` (UTF-8) to ``path`` atomically (:func:`write_atomic`)."""
    return write_atomic(path, lambda f: f.write(text.encode()))


def write_png_atomic(path: Path, image: np.ndarray) -> Path:
    """Writes ``image`` (``(H, W)`` or ``(H, W, 3)`` uint8) as a PNG to ``path`` atomically (:func:`write_atomic`)."""
    return write_atomic(path, lambda f: Image.fromarray(image).save(f, format="PNG"))
