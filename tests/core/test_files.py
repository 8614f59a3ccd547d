"""epose.core.files: whole files and folders or none."""

import json
import os
import subprocess
import sys

import pytest

from epose.core import cli, files

from tests._processes import dead_pid, owned_lock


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


# === Leftovers of killed writers ===


def test_a_kill_between_the_two_renames_leaves_a_backup_that_the_next_writer_puts_back(tmp_path):
    # What a writer killed between replace_directory's renames leaves: no folder, its backup, its
    # finished temporary and its lock.
    target = tmp_path / "saved"
    _folder(tmp_path / ".saved.k1lled00.old", **{"a.txt": "old"})
    _folder(tmp_path / ".saved.k1lled01.tmp", **{"b.txt": "new"})
    owned_lock(tmp_path / ".saved.lock", dead_pid())
    with files.atomic_directory(target) as folder:
        assert (target / "a.txt").read_text() == "old"
        assert set(os.listdir(tmp_path)) == {".saved.lock", folder.name, "saved"}
        (folder / "c.txt").write_text("newest")
    assert os.listdir(target) == ["c.txt"] and os.listdir(tmp_path) == ["saved"]


def test_clear_leftovers_restores_a_missing_folder_and_removes_stale_scratch_of_this_output_only(tmp_path):
    target = tmp_path / "ds"
    _folder(tmp_path / ".ds.k1lled00.old", **{"info.yml": "old"})
    assert [p.name for p in files.clear_leftovers(target)] == [".ds.k1lled00.old"]
    assert os.listdir(target) == ["info.yml"] and os.listdir(tmp_path) == ["ds"]

    _folder(tmp_path / ".ds.k1lled01.old", **{"info.yml": "older"})
    (tmp_path / ".ds.k1lled02.tmp").write_bytes(b"half")  # write_atomically's temporary
    _folder(tmp_path / ".ds.v2.k1lled03.tmp")  # the output ds.v2's, not ds's
    cleared = files.clear_leftovers(target)
    assert sorted(p.name for p in cleared) == [".ds.k1lled01.old", ".ds.k1lled02.tmp"]
    assert sorted(os.listdir(tmp_path)) == [".ds.v2.k1lled03.tmp", "ds"]
    assert (target / "info.yml").read_text() == "old"
    assert files.clear_leftovers(tmp_path / "missing" / "ds") == [] and not (tmp_path / "missing").exists()


def test_replace_directory_puts_a_backup_back_before_it_replaces(tmp_path):
    target = tmp_path / "ds"
    _folder(tmp_path / ".ds.k1lled00.old", **{"a.txt": "old"})
    new = _folder(tmp_path / "ds.tmp-new", **{"b.txt": "new"})
    files.replace_directory(new, target)
    assert os.listdir(target) == ["b.txt"] and os.listdir(tmp_path) == ["ds"]


def test_a_live_writers_scratch_is_kept_and_a_second_writer_is_refused(tmp_path):
    target = tmp_path / "saved"
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        lock = owned_lock(tmp_path / ".saved.lock", other.pid)
        scratch = _folder(tmp_path / ".saved.w0rking0.tmp", **{"a.txt": "half"})
        with pytest.raises(files.OutputLocked, match=rf"saved is being written by process {other.pid} on .*"
                                                     rf"remove the lock file .*\.saved\.lock"):
            files.clear_leftovers(target)
        with pytest.raises(cli.InputError, match="is being written"):  # exit 2 in every command
            with files.atomic_directory(target):
                pass
        assert sorted(os.listdir(tmp_path)) == [".saved.lock", ".saved.w0rking0.tmp"]
        assert (scratch / "a.txt").read_text() == "half" and json.loads(lock.read_text())["pid"] == other.pid
    finally:
        other.kill()
        other.wait()
    files.clear_leftovers(target)  # its writer is gone now
    assert os.listdir(tmp_path) == []


def test_atomic_files_replace_files_together_or_not_at_all(tmp_path):
    xml, weights = tmp_path / "m.xml", tmp_path / "m.bin"
    xml.write_text("old graph")
    weights.write_text("old weights")
    with pytest.raises(RuntimeError, match="conversion failed"):
        with files.atomic_files(xml, weights) as folder:
            (folder / "m.bin").write_text("half")
            raise RuntimeError("conversion failed")
    with pytest.raises(FileNotFoundError, match="wrote no m.bin"):
        with files.atomic_files(xml, weights) as folder:
            (folder / "m.xml").write_text("graph without weights")
    assert (xml.read_text(), weights.read_text()) == ("old graph", "old weights")
    with files.atomic_files(xml, weights) as folder:
        (folder / "scratch").mkdir()
        for name in ("m.xml", "m.bin", "scratch/saved_model.pb"):
            (folder / name).write_text(f"new {name}")
        assert (xml.read_text(), weights.read_text()) == ("old graph", "old weights")
    assert (xml.read_text(), weights.read_text()) == ("new m.xml", "new m.bin")
    assert sorted(os.listdir(tmp_path)) == ["m.bin", "m.xml"]


def test_a_replacement_killed_between_its_files_is_detected_and_finished_by_the_next_writer(tmp_path):
    # The state a kill between the two moves leaves: the new weights in place, the old graph, and the
    # complete replacement with the new graph still in it.
    xml, weights = tmp_path / "m.xml", tmp_path / "m.bin"
    xml.write_text("old graph")
    weights.write_text("new weights")
    pending = _folder(tmp_path / ".m.xml.k1lled00.new", **{"m.xml": "new graph"})
    assert files.unfinished_replacement(xml) == pending
    (tmp_path / ".m.xml.k1lled01.tmp").mkdir()  # a later writer killed while converting
    (tmp_path / ".m.xml.old").write_text("backup")  # the fixed backup names of the earlier OpenVINO writer
    (tmp_path / ".m.bin.old").write_text("backup")
    files.clear_leftovers(xml, [weights])
    assert (xml.read_text(), weights.read_text()) == ("new graph", "new weights")
    assert sorted(os.listdir(tmp_path)) == ["m.bin", "m.xml"] and files.unfinished_replacement(xml) is None
    pending.mkdir()  # killed after the last move, before the folder went: the pair is whole
    assert files.unfinished_replacement(xml) is None
