"""``jaxav.files``: output folders checked before a run, and writes that leave the old
file or the new one whatever fails (a full disk, a stop between the two steps)."""

import errno
import os

import numpy as np
import pytest

from jaxav import files


def test_output_dir_creates_the_folder_and_refuses_a_file_or_a_path_under_one(tmp_path):
    assert files.output_dir(tmp_path / "a" / "b", "--out") == tmp_path / "a" / "b"
    assert (tmp_path / "a" / "b").is_dir()
    (tmp_path / "file").write_text("x")
    with pytest.raises(files.OutputError, match=r"--out .*file: is a file, not a directory"):
        files.output_dir(tmp_path / "file", "--out")
    with pytest.raises(files.OutputError, match=r"--workdir .*file/sub: cannot be written \(Not a directory\)"):
        files.output_dir(tmp_path / "file" / "sub", "--workdir")
    assert (tmp_path / "file").read_text() == "x"


def test_atomic_write_replaces_the_file_and_leaves_no_temporary_file(tmp_path):
    path = files.atomic_write(tmp_path / "new" / "f.bin", b"first")
    files.atomic_write(path, b"second")
    assert path.read_bytes() == b"second" and os.listdir(path.parent) == ["f.bin"]
    files.atomic_write_npz(tmp_path / "a.npz", x=np.arange(3))
    np.testing.assert_array_equal(np.load(tmp_path / "a.npz")["x"], np.arange(3))


class _FullFile:
    """A file whose writes fail as on a full disk."""

    def __init__(self, path, mode):
        self.file = open(path, mode)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.file.close()

    def write(self, data):
        self.file.write(data[: len(data) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.parametrize("failing", ["write", "fsync", "replace"])
def test_a_failed_write_is_an_output_error_and_leaves_the_old_file(tmp_path, monkeypatch, failing):
    """A full disk at each step of the write: the old content stays, nothing else is left."""
    path = files.atomic_write(tmp_path / "f.txt", b"old")

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    if failing == "write":
        monkeypatch.setattr(files, "open", lambda *a, **k: _FullFile(*a, **k), raising=False)
    else:
        monkeypatch.setattr(files.os, failing, full)
    with pytest.raises(files.OutputError, match=rf"{path}: cannot be written \(No space left on device\)"):
        files.atomic_write(path, b"new")
    monkeypatch.undo()
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["f.txt"]


def test_a_writer_stopped_before_the_rename_leaves_the_old_file_and_a_stray_temporary_file_is_removed(
        tmp_path, monkeypatch):
    path = files.atomic_write(tmp_path / "f.txt", b"old")

    def stopped(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(files.os, "replace", stopped)
    with pytest.raises(KeyboardInterrupt):
        files.atomic_write(path, b"new")
    monkeypatch.undo()
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["f.txt"]
    stray = tmp_path / "sub" / ".f.txt.1234.tmp"  # what a kill -9 in the middle of a write leaves
    files.atomic_write(stray, b"half")
    assert files.remove_temp_files(tmp_path) == [stray] and not stray.exists()


def test_load_npz_reads_an_archive_whole_or_names_the_file(tmp_path):
    files.atomic_write_npz(tmp_path / "a.npz", x=np.arange(3), y=np.eye(2))
    assert {k: v.tolist() for k, v in files.load_npz(tmp_path / "a.npz").items()} == {"x": [0, 1, 2],
                                                                                        "y": [[1, 0], [0, 1]]}
    np.save(tmp_path / "b.npy", np.arange(3))
    (tmp_path / "c.npz").write_bytes((tmp_path / "a.npz").read_bytes()[:-30])
    for name, reason in [("b.npy", "not an .npz archive"), ("c.npz", "BadZipFile"), ("d.npz", "FileNotFoundError")]:
        with pytest.raises(files.UnreadableFileError, match=rf"{name}: unreadable \(.*{reason}"):
            files.load_npz(tmp_path / name)
