"""Staging folders: a complete staging folder is published under its final name, and a writer
that loses the race to another uses the winner's copy."""

import pytest

from ttp_rl.data.staging import publish, staging_dir


def test_publish_renames_and_a_late_writer_uses_the_first_copy(tmp_path):
    final = tmp_path / "ds"
    first = staging_dir(final)
    (first / "meta").mkdir()
    (first / "meta" / "info.json").write_text("first")
    assert publish(first, final, marker="meta/info.json") == final and not first.exists()
    late = tmp_path / ".ds.tmp-late"
    (late / "meta").mkdir(parents=True)
    (late / "meta" / "info.json").write_text("late")
    assert publish(late, final, marker="meta/info.json") == final
    assert (final / "meta" / "info.json").read_text() == "first" and not late.exists()


def test_publish_raises_when_the_final_folder_is_not_a_complete_copy(tmp_path):
    final = tmp_path / "ds"
    (final / "junk").mkdir(parents=True)  # not empty, no marker: os.rename fails
    tmp = staging_dir(final)
    (tmp / "x").write_text("x")
    with pytest.raises(OSError):
        publish(tmp, final, marker="meta/info.json")
