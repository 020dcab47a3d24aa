"""The suite's cells: task-major order, one cell per untrained policy, an atomic cache that a
resumed suite reads back instead of recomputing, and refusal of a cell cached with other
settings."""

import json

import pytest

from ttp_rl.suite.cells import (
    Cell,
    CellMismatch,
    CellStore,
    cell_key,
    completeness,
    finished_records,
    make_cells,
    run_cells,
)


def test_cells_are_task_major_and_untrained_policies_run_once():
    cells = make_cells(["A", "B"], ["expert", "ttp", "blind"], [0, 1])
    assert [c.name for c in cells[:5]] == ["A/expert", "A/ttp-seed0", "A/ttp-seed1",
                                           "A/blind-seed0", "A/blind-seed1"]
    assert len(cells) == 10 and cells[5] == Cell("B", "expert")
    with pytest.raises(ValueError, match="must not repeat"):
        make_cells(["A"], ["ttp", "ttp"], [0])
    with pytest.raises(ValueError, match="needs tasks"):
        make_cells([], ["ttp"], [0])


def test_a_killed_suite_resumes_without_recomputing_finished_cells(tmp_path):
    store = CellStore(tmp_path)
    cells = make_cells(["A"], ["expert", "ttp"], [0, 1])
    calls = []

    def compute(cell, folder):
        calls.append(cell.name)
        if cell.name == "A/ttp-seed1" and len(calls) == 3:
            raise KeyboardInterrupt  # killed in the middle of the third cell
        return {"value": len(calls)}

    with pytest.raises(KeyboardInterrupt):
        run_cells(cells, store=store, compute=compute, settings=lambda c: {"episodes": 5},
                  progress_mode="off")
    assert calls == ["A/expert", "A/ttp-seed0", "A/ttp-seed1"]
    assert not store.done(Cell("A", "ttp", 1)) and store.done(Cell("A", "ttp", 0))
    before = (tmp_path / "A/expert/cell.json").stat().st_mtime_ns
    records = run_cells(cells, store=store, compute=compute,
                        settings=lambda c: {"episodes": 5}, progress_mode="off")
    assert calls[3:] == ["A/ttp-seed1"]  # only the unfinished cell
    assert (tmp_path / "A/expert/cell.json").stat().st_mtime_ns == before
    assert [r["result"]["value"] for r in records] == [1, 2, 4]
    assert records[1]["seed"] == 0 and records[0]["seed"] is None
    on_disk = json.loads((tmp_path / "A/ttp-seed1/cell.json").read_text())
    assert on_disk["key"] == cell_key(Cell("A", "ttp", 1), {"episodes": 5})
    rev = on_disk["code"]["revision"]  # the code that made it (None outside a git checkout)
    assert rev is None or len(rev) == 40


def test_a_cell_cached_with_other_settings_is_refused_naming_both(tmp_path):
    store = CellStore(tmp_path)
    cells = [Cell("A", "expert")]
    run_cells(cells, store=store, compute=lambda c, f: {"v": 1},
              settings=lambda c: {"episodes": 5}, progress_mode="off")
    with pytest.raises(CellMismatch, match="settings key .* the suite's is"):
        run_cells(cells, store=store, compute=lambda c, f: {"v": 2},
                  settings=lambda c: {"episodes": 50}, progress_mode="off")
    (tmp_path / "A/expert/cell.json").write_text("{not json")
    with pytest.raises(CellMismatch, match="cannot read the cached cell"):
        store.load(cells[0])


def test_the_work_so_far_is_the_finished_cells_and_names_the_rest(tmp_path):
    store = CellStore(tmp_path)
    cells = make_cells(["A"], ["expert", "ttp"], [0, 1])
    run_cells(cells[:2], store=store, compute=lambda c, f: {"v": c.name},
              settings=lambda c: {"episodes": 5}, progress_mode="off")
    records, missing = finished_records(cells, store=store, settings=lambda c: {"episodes": 5})
    assert [r["result"]["v"] for r in records] == ["A/expert", "A/ttp-seed0"]
    assert missing == [Cell("A", "ttp", 1)] and not store.done(Cell("A", "ttp", 1))
    assert completeness(cells, missing) == {"total": 3, "finished": 2, "missing": ["A/ttp-seed1"]}
    with pytest.raises(CellMismatch, match="settings key"):  # other settings are refused here too
        finished_records(cells, store=store, settings=lambda c: {"episodes": 50})
