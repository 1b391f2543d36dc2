"""Output folders that always hold one complete run, even after a ``kill -9``.

``bench`` writes a run's files into a fresh hidden folder beside ``--out`` and swaps it in at
the end with one rename: on Linux ``renameat2(RENAME_EXCHANGE)``, which is atomic; elsewhere
(or on a file system without it) ``out`` is renamed aside and the new folder renamed in, and a
kill between those two renames leaves ``out`` missing, with the previous run beside it.

The swap drops every file of the previous bench run (so stale figures of other scenarios go)
and carries over, by hard link, the files the bench does not own (``simulate``'s traces, a
note). A folder holding sub-folders, or the working directory itself, is refused: replacing it
would lose them. A kill leaves the hidden folder behind; the next run in the same place removes
those whose process is gone.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fnmatch
import math
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from tunebench.display import text
from tunebench.errors import TunebenchError

__all__ = [
    "OutputError",
    "check_file_writable",
    "check_replaceable",
    "json_ready",
    "owned_by",
    "remove_stale_stages",
    "replaced_folder",
    "write_together",
]

_STAGE = "tunebench"  # hidden sibling folders are named .<out>.tunebench-<pid>-<random>


class OutputError(TunebenchError):
    """An output folder that cannot take a run."""


def _nearest_existing(path: Path) -> Path:
    folder = path.parent
    while not folder.exists() and folder.parent != folder:
        folder = folder.parent
    return folder


def writable_folder(folder: Path) -> str:
    """Why files cannot be made in the existing ``folder`` ("" if they can): a probe file is
    made and removed there (``os.access`` says yes to root even on ``/proc``)."""
    if not folder.is_dir():
        return f"{text(folder)} is a file, not a folder"
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".tunebench-probe.")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        return f"cannot write in {text(folder)}: {exc.strerror or type(exc).__name__}"
    return ""


def check_file_writable(path: str | Path, option: str) -> None:
    """Refuse now, before any work, a file ``path`` (given as ``option``) that could not be
    written later: a folder, a path under a file, a folder nobody may write in. Nothing is
    created (the writers make missing folders)."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{option} {text(path)} is a folder; give a file name")
    reason = writable_folder(_nearest_existing(path))
    if reason:
        raise OutputError(f"{option} {text(path)}: {reason}")


def _stage_prefix(out: Path, pid: int | None = None) -> str:
    return f".{out.name}.{_STAGE}-" + ("" if pid is None else f"{pid}-")


def check_replaceable(out: Path) -> None:
    """Fail now, before simulating, if swapping ``out`` for a new run would lose anything."""
    here = Path.cwd().resolve()
    target = out.resolve()
    if target == here or target in here.parents:
        raise OutputError(
            f"cannot write to output folder {text(out)}: it holds the working directory;"
            " give the bench a folder of its own"
        )
    if target.is_dir():
        folders = sorted(p.name for p in target.iterdir() if p.is_dir())
        if folders:
            raise OutputError(
                f"cannot write to output folder {text(out)}: it holds folders"
                f" ({text(', '.join(folders))}) that a new run would replace;"
                " give the bench a folder of its own"
            )


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale_stages(out: Path) -> None:
    """Remove the hidden folders that killed runs left beside ``out``."""
    prefix = _stage_prefix(out)
    if not out.parent.is_dir():
        return
    for path in out.parent.glob(f"{_glob_escape(prefix)}*"):
        pid_text = path.name[len(prefix) :].split("-", 1)[0]
        if pid_text.isdigit() and int(pid_text) != os.getpid() and not _alive(int(pid_text)):
            shutil.rmtree(path, ignore_errors=True)


def _glob_escape(name: str) -> str:
    """``name`` as a glob pattern matching only itself."""
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths in one atomic step (Linux renameat2); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):  # a libc without it (glibc < 2.28, musl)
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p]
    renameat2.argtypes += [ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):  # the file system cannot
        return False
    raise OSError(err, os.strerror(err), os.fsdecode(b))


def _carry_over(old: Path, new: Path, owned: Callable[[str], bool]) -> None:
    """Hard-link (else copy) into ``new`` the files of ``old`` that the run does not own."""
    for path in old.iterdir():
        if path.is_file() and not owned(path.name) and not (new / path.name).exists():
            try:
                os.link(path, new / path.name)
            except OSError:
                shutil.copy2(path, new / path.name)


def _swap_in(stage: Path, out: Path, owned: Callable[[str], bool]) -> None:
    if not out.exists():
        try:
            os.rename(stage, out)  # atomic
            return
        except OSError:  # out appeared meanwhile: swap as below
            pass
    _carry_over(out, stage, owned)
    if _exchange(stage, out):
        shutil.rmtree(stage)  # now the previous run
        return
    trash = Path(tempfile.mkdtemp(dir=out.parent, prefix=_stage_prefix(out, os.getpid())))
    os.rename(out, trash / out.name)
    os.rename(stage, out)
    shutil.rmtree(trash)


@contextlib.contextmanager
def replaced_folder(out: Path, owned: Callable[[str], bool]) -> Iterator[Path]:
    """A fresh, empty folder beside ``out`` to write a run into; on leaving the block without
    an exception it replaces ``out`` (see the module docstring), else it is removed.

    ``owned(name)``: whether a file name in the old ``out`` belongs to the run (and is dropped).
    """
    check_replaceable(out)
    out = Path(os.path.abspath(out))
    remove_stale_stages(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(dir=out.parent, prefix=_stage_prefix(out, os.getpid())))
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise OutputError(f"cannot write to output folder {text(out)}: {reason}") from None
    try:
        os.chmod(stage, 0o777 & ~_umask())  # mkdtemp makes 0700; give the usual folder mode
        yield stage
        _swap_in(stage, out, owned)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def owned_by(names: Iterable[str], patterns: Iterable[str]) -> Callable[[str], bool]:
    """``owned`` for :func:`replaced_folder`: listed names, glob patterns, temporary files."""
    listed = set(names)
    globs = [*patterns, ".*.tmp", ".tunebench-probe.*"]
    return lambda name: name in listed or any(fnmatch.fnmatchcase(name, g) for g in globs)


def write_together(files: Iterable[tuple[Path, Callable[[BinaryIO], object]]]) -> None:
    """Write files that belong together (a trace and its plot): ``write(fh)`` fills each
    one's temporary file first, then they are all renamed in, so a failure part-way (a plot
    that cannot be drawn) leaves none of them."""
    temps: list[tuple[Path, Path]] = []
    try:
        for path, write in files:
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
            temps.append((Path(tmp), path))
            with os.fdopen(fd, "wb") as fh:
                write(fh)
            os.chmod(tmp, 0o666 & ~_umask())
        for tmp, path in temps:
            os.replace(tmp, path)
    finally:
        for tmp, _ in temps:
            tmp.unlink(missing_ok=True)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def json_ready(value: Any) -> Any:
    """JSON has no inf/NaN: non-finite numbers become null; numpy scalars become Python."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (tuple, list, np.ndarray)):
        return [json_ready(v) for v in value]
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    return value
