"""One I/O layer: atomic file and directory writers and the ``--out`` checks.

Every writer of the package goes through this module, so a crash, a full disk or Ctrl-C never
leaves a half-written file or result folder behind:

* :func:`atomic_write` writes one file (text, bytes, or through a callback such as
  ``fig.savefig``) to a temporary file next to it, then renames it into place;
* :class:`atomic_dir` builds a whole folder next to its destination and swaps it in only once
  complete (a previous result there is removed only once the new one is in place);
* :func:`check_output_dir` is the ``--out`` check every command runs before minutes of work:
  the parent is writable, and the destination is new, empty, or a previous spacempc result.

Files get the permissions ``open()`` would give them (``0o666 & ~umask``), folders
``0o777 & ~umask`` (``tempfile`` alone makes them private).

    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_dir(d / "result") as tmp:
    ...     _ = atomic_write(tmp / "metrics.json", "{}")
    >>> (d / "result" / "metrics.json").read_text()
    '{}'
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

__all__ = ["OutputError", "RESULT_MARKERS", "umask", "atomic_write", "write_json", "atomic_dir",
           "check_output_dir", "check_writable_dir"]

#: Files that mark a folder as a spacempc result, which ``--out`` may replace.
RESULT_MARKERS = ("metrics.json", "summary.json")


class OutputError(OSError):
    """An output directory cannot be created, written or replaced."""


def umask() -> int:
    """The process umask (read without changing it for good)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike, data: str | bytes | Callable[[Path], Any], *,
                 fsync: bool = True) -> Path:
    """Write ``path`` atomically: a temporary file in the same folder, renamed into place.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file; its folder must exist.
    data : str, bytes or callable
        ``str`` is written as UTF-8, ``bytes`` as is; a callable is called with the temporary
        path (same suffix as ``path``) and must write it, e.g. ``lambda p: fig.savefig(p)``.
    fsync : bool, default True
        Flush the file to disk before the rename (text and bytes only).

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp", dir=path.parent)
    try:
        if callable(data):
            os.close(fd)
            data(Path(tmp))
        else:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data.encode("utf-8") if isinstance(data, str) else bytes(data))
                if fsync:
                    fh.flush()
                    os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


def write_json(path: str | os.PathLike, obj: Any, **dumps_kwargs) -> Path:
    """``obj`` as JSON (NaN and infinities as ``null``, numpy types as Python ones), atomically."""
    from spacempc.sim.result import to_jsonable

    dumps_kwargs.setdefault("indent", 2)
    text = json.dumps(to_jsonable(obj), allow_nan=False, **dumps_kwargs)
    return atomic_write(path, text + "\n")


def _follow(out_dir: str | os.PathLike) -> Path:
    """The absolute ``--out`` path, a symbolic link followed to its target (so the target gets
    the result, not a folder in place of the link); a dangling link is refused."""
    out = Path(out_dir).expanduser().absolute()
    if out.is_symlink():
        target = out.resolve()
        if not target.exists():
            raise OutputError(f"--out {out_dir}: is a dangling symbolic link (to {os.readlink(out)})")
        return target
    return out


def check_output_dir(out_dir: str | os.PathLike, *, markers: Iterable[str] = RESULT_MARKERS,
                     what: str = "a spacempc result") -> Path:
    """Fail early (:class:`OutputError`) if ``out_dir`` cannot receive a result.

    It fails when its parent cannot be created or written, when it is a file, or when it is a
    non-empty directory without any of ``markers`` (not a previous result): a result directory
    is replaced, anything else is never deleted. Returns the absolute path.
    """
    out = _follow(out_dir)
    markers = tuple(markers)
    try:
        if os.path.ismount(out):
            raise OutputError(f"--out {out_dir}: is a mount point; a result cannot be swapped in there "
                              "atomically (give a folder inside it)")
        if out.exists():
            if not out.is_dir():
                raise OutputError(f"--out {out_dir}: exists and is not a directory")
            entries = list(out.iterdir())
            if entries and not any((out / m).is_file() for m in markers):
                raise OutputError(
                    f"--out {out_dir}: is a non-empty directory that is not {what}; "
                    "refusing to replace it (choose a new or empty directory)"
                )
        parent = out.parent
        for anc in (parent, *parent.parents):
            if anc.exists():
                if not anc.is_dir():
                    raise OutputError(f"--out {out_dir}: {anc} is a file, not a directory")
                break
        parent.mkdir(parents=True, exist_ok=True)
        probe = tempfile.mkdtemp(prefix=f".{out.name}.probe-", dir=parent)  # really writable?
        os.rmdir(probe)
    except OutputError:
        raise
    except PermissionError:
        raise OutputError(f"--out {out_dir}: {out.parent} is not writable") from None
    except OSError as e:
        raise OutputError(f"--out {out_dir}: cannot write in {out.parent}: {e.strerror or e}") from None
    return out


def check_writable_dir(out_dir: str | os.PathLike) -> Path:
    """Fail early (:class:`OutputError`) unless ``out_dir`` is, or can be created as, a writable
    directory whose other files are kept (the benchmark's results folder). Returns the absolute
    path."""
    out = Path(out_dir).expanduser().absolute()
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out_dir}: exists and is not a directory")
    for anc in (out, *out.parents):
        if anc.exists():
            if not anc.is_dir():
                raise OutputError(f"--out {out_dir}: {anc} is a file, not a directory")
            if not os.access(anc, os.W_OK | os.X_OK):
                raise OutputError(f"--out {out_dir}: {anc} is not writable")
            break
    return out


class atomic_dir:
    """Context manager: yields a fresh temporary directory next to ``out_dir``; on success it
    replaces ``out_dir`` with it, on any exception it is deleted and ``out_dir`` is untouched.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Destination folder.
    check : bool, default True
        Run :func:`check_output_dir` first (refuses a non-empty folder that is not a result).
        ``False`` replaces whatever folder is there (the caller has checked).

    Examples
    --------
    >>> with atomic_dir("out/direct") as tmp:            # doctest: +SKIP
    ...     (tmp / "metrics.json").write_text("{}")
    """

    def __init__(self, out_dir: str | os.PathLike, *, check: bool = True):
        if check:
            self.out = check_output_dir(out_dir)
        else:
            self.out = Path(out_dir).expanduser().absolute()
            if self.out.exists() and not self.out.is_dir():
                raise NotADirectoryError(f"out_dir: expected a directory path, got an existing file {self.out}")
            self.out.parent.mkdir(parents=True, exist_ok=True)
        self.tmp: Path | None = None

    def __enter__(self) -> Path:
        try:
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.tmp-", dir=self.out.parent))
        except OSError as e:
            raise OutputError(f"--out {self.out}: cannot create a directory next to it: "
                              f"{e.strerror or e}") from None
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self.tmp is None:  # pragma: no cover - __enter__ failed
            return False
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return False
        try:
            self._commit()
        except OSError as e:
            shutil.rmtree(self.tmp, ignore_errors=True)
            raise OutputError(f"--out {self.out}: cannot move the result into place: "
                              f"{e.strerror or e}") from None
        return False

    def _commit(self) -> None:
        os.chmod(self.tmp, 0o777 & ~umask())  # mkdtemp makes it 0700
        out = self.out
        if out.exists() and any(out.iterdir()):
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.rmdir(old)
            os.rename(out, old)
            try:
                os.rename(self.tmp, out)
            except OSError:
                os.rename(old, out)  # put the previous result back
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            if out.exists():
                os.rmdir(out)
            os.rename(self.tmp, out)
