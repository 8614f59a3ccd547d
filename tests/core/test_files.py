"""epose.core.files: whole files and folders or none."""

import os

import pytest

from epose.core import files


def test_writes_text_and_bytes_and_creates_the_folder(tmp_path):
    path = files.write_atomically(tmp_path / "new" / "a.json", '{"é": 1}')
    assert path.read_text(encoding="utf-8") == '{"é": 1}'
    files.write_atomically(path, b"\x00\x01")
    assert path.read_bytes() == b"\x00\x01"
    assert os.listdir(path.parent) == ["a.json"]


def test_the_written_file_has_the_mode_of_any_new_file(tmp_path):
    old = os.umask(0o027)
    try:
        path = files.write_atomically(tmp_path / "state.json", "{}")
        (tmp_path / "plain.json").write_text("{}")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == (tmp_path / "plain.json").stat().st_mode & 0o777 == 0o640


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "report.json"
    path.write_text("good")

    def fail(source, target):
        raise OSError("disk full")

    monkeypatch.setattr(files.os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        files.write_atomically(path, "half")
    assert path.read_text() == "good"
    assert os.listdir(tmp_path) == ["report.json"]


def _folder(path, **files):
    path.mkdir()
    for name, text in files.items():
        (path / name).write_text(text)
    return path


def test_atomic_directory_creates_and_replaces_a_folder(tmp_path):
    target = tmp_path / "out" / "saved"
    with files.atomic_directory(target) as folder:
        assert folder.parent == target.parent and not target.exists()
        (folder / "a.txt").write_text("first")
    assert sorted(os.listdir(target)) == ["a.txt"]
    with files.atomic_directory(target) as folder:
        (folder / "b.txt").write_text("second")
        assert (target / "a.txt").read_text() == "first"  # the old folder stays until the new one is complete
    assert sorted(os.listdir(target)) == ["b.txt"]
    assert os.listdir(target.parent) == ["saved"]  # no temporary or backup left


def test_a_failed_block_keeps_the_old_folder(tmp_path):
    target = _folder(tmp_path / "saved", **{"a.txt": "old"})
    with pytest.raises(RuntimeError, match="writer failed"):
        with files.atomic_directory(target) as folder:
            (folder / "a.txt").write_text("half")
            raise RuntimeError("writer failed")
    assert (target / "a.txt").read_text() == "old"
    assert os.listdir(tmp_path) == ["saved"]


def test_a_failed_final_rename_restores_the_old_folder(tmp_path, monkeypatch):
    target = _folder(tmp_path / "saved", **{"a.txt": "old"})
    new = _folder(tmp_path / "new", **{"b.txt": "new"})
    real_replace = os.replace

    def replace(source, destination):
        if str(source) == str(new):
            raise OSError("disk gone")
        real_replace(source, destination)

    monkeypatch.setattr(files.os, "replace", replace)
    with pytest.raises(OSError, match="disk gone"):
        files.replace_directory(new, target)
    assert os.listdir(target) == ["a.txt"] and sorted(os.listdir(tmp_path)) == ["new", "saved"]


def test_atomic_directory_refuses_to_replace_a_file(tmp_path):
    path = tmp_path / "model.onnx"
    path.write_text("x")
    with pytest.raises(NotADirectoryError, match="is a file"):
        with files.atomic_directory(path):
            pass
    assert path.read_text() == "x"
