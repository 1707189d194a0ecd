"""Writing files so that a stop or a fault never leaves a corrupt one.

``atomic_write`` writes a temporary file beside its target, flushes it to the disk and
renames it over the target (``os.replace``), so a killed writer leaves the old file or
the new one, never half of one, and at most a hidden ``.NAME.PID.tmp`` file that
``remove_temp_files`` deletes; a write that fails (a full disk, a read-only directory)
leaves the old file as it was and raises ``OutputError`` naming the file.
``output_dir`` checks a run's output directory before any work is done, so that a
path that is a file or cannot be written is a one-line error at the start, not a
traceback after the first hour. ``load_npz`` reads an ``.npz`` archive back whole or
raises ``UnreadableFileError`` naming it, whatever the damage.
"""

from __future__ import annotations

import contextlib
import io
import os
import pathlib
import re
import tempfile
import zipfile

import numpy as np

PathLike = str | os.PathLike
_TEMP_PATTERN = re.compile(r"^\..+\.\d+\.tmp$")


class OutputError(ValueError):
    """An output file or directory that cannot be created or written; the message
    names it and the reason."""


class UnreadableFileError(ValueError):
    """A saved file that does not read back whole (truncated, damaged, of another
    format); the message names it and the reason."""


# What reading a damaged archive raises, from the file system, zipfile and numpy's .npy parser.
_NPZ_ERRORS = (OSError, ValueError, KeyError, EOFError, RuntimeError, NotImplementedError, zipfile.BadZipFile)


def _reason(error: OSError) -> str:
    return error.strerror or type(error).__name__


def output_dir(path: PathLike, what: str) -> pathlib.Path:
    """Creates the directory ``path`` (and its parents) and checks that files can be
    created in it; ``OutputError`` naming ``what`` (e.g. ``"--out"``) and the path if
    it is a file, lies under a file or is not writable."""
    path = pathlib.Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{what} {path}: is a file, not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as e:
        raise OutputError(f"{what} {path}: cannot be written ({_reason(e)})") from None
    return path


def atomic_write(path: PathLike, data: bytes) -> pathlib.Path:
    """Writes ``data`` to ``path`` atomically (module docstring), creating the
    directory if needed; returns the path."""
    path = pathlib.Path(path)
    temp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(temp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temp, path)
    except OSError as e:
        raise OutputError(f"{path}: cannot be written ({_reason(e)}); an earlier file there is unchanged") from None
    finally:
        with contextlib.suppress(OSError):
            temp.unlink(missing_ok=True)
    return path


def atomic_write_npz(path: PathLike, **arrays) -> pathlib.Path:
    """``np.savez`` of ``arrays`` to ``path``, atomically (``atomic_write``)."""
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return atomic_write(path, buffer.getvalue())


def load_npz(path: PathLike) -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` archive ``path``, read whole (its CRCs checked);
    ``UnreadableFileError`` naming the file for one that is missing, truncated, damaged
    or not an archive."""
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise ValueError("a single .npy array, not an .npz archive")
        with data:
            return {name: data[name] for name in data.files}
    except _NPZ_ERRORS as e:
        raise UnreadableFileError(f"{path}: unreadable ({type(e).__name__}: {e})") from None


def remove_temp_files(directory: PathLike) -> list[pathlib.Path]:
    """Deletes the temporary files that killed ``atomic_write`` calls left anywhere
    under ``directory``; returns their sorted paths. Not while another writer is active."""
    stray = sorted(p for p in pathlib.Path(directory).rglob(".*.tmp") if _TEMP_PATTERN.match(p.name))
    for path in stray:
        path.unlink()
    return stray
