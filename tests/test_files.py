"""epose.core.files.write_atomically: whole files or none."""

import os

import pytest

from epose.core import files


def test_writes_text_and_bytes_and_creates_the_folder(tmp_path):
    path = files.write_atomically(tmp_path / "new" / "a.json", '{"é": 1}')
    assert path.read_text(encoding="utf-8") == '{"é": 1}'
    files.write_atomically(path, b"\x00\x01")
    assert path.read_bytes() == b"\x00\x01"
    assert os.listdir(path.parent) == ["a.json"]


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
