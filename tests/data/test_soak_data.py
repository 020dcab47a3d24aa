"""The loader fuzz (benchmarks/soak_data.py), short version: every corruption of its quick subset
is rejected cleanly by the check, the reader and the training sampler; the clean datasets pass."""

import json
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

BENCH_DIR = Path(__file__).resolve().parents[2] / "benchmarks"


@pytest.fixture(scope="module")
def bench():
    # imported by name (its catalogue modules are imported so, and its child processes unpickle
    # their target function from sys.modules["soak_data"])
    sys.path.insert(0, str(BENCH_DIR))
    import soak_data

    return soak_data


def test_catalogue_has_30_distinct_corruptions(bench):
    names = [c.name for c in bench._corruptions.CASES]
    assert len(names) == len(set(names)) and len(names) >= 30
    quick = [c for c in bench._corruptions.CASES if c.quick]
    assert len(quick) >= 15 and {c.version for c in quick} == {"v3.0", "v2.1"}


def test_quick_fuzz_rejects_every_case_cleanly(bench, capsys):
    result = bench.main(["--quick", "--seed", "3", "--timeout", "60"])
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == result
    assert result["clean_accepted"] == {"v3.0": True, "v2.1": True}
    assert result["failures"] == []
    assert result["cases"] == len([c for c in bench._corruptions.CASES if c.quick])
    assert result["rejected_cleanly"] == result["cases"]
    for name, row in result["by_case"].items():
        assert (row["check"], row["reader"], row["sampler"]) == ("rejected",) * 3, name
        assert "\n" not in row["message"] and row["message"].startswith(("data/", "meta/", "videos/")), name
    # a few messages in full: file, episode, frame, key and the expected value
    by = result["by_case"]
    assert "episode 1 frame " in by["nan_state"]["message"] and "key observation.state: non-finite" in by["nan_state"]["message"]
    assert "frame_index must count 0..T-1: expected " in by["frame_index_gap"]["message"]
    assert "unknown embodiment 'octopus'; known embodiments: human_mano" in by["unknown_embodiment"]["message"]
    assert by["video_garbled_frames"]["message"].split(": ")[0].endswith("file-000.mp4")


def test_a_bare_error_or_a_silent_accept_is_a_failure(bench, tmp_path):
    """The judge itself: what would count against the project."""
    where = bench._corruptions.Where(("data/x.parquet",), episode=1, frame=2, key="action")
    path = tmp_path / "data/x.parquet"
    assert bench.judge(KeyError("action"), tmp_path, where)[0] == "unclean"
    assert bench.judge(ValueError(f"{path}: episode 1 frame 2 key action:\n  NaN"), tmp_path, where)[0] == "unclean"
    assert bench.judge(ValueError(f"{path}: episode 1 key action: NaN"), tmp_path, where)[0] == "unlocated"
    assert bench.judge(ValueError(f"{path}: episode 1 frame 2 key action: NaN"), tmp_path, where)[0] == "rejected"


def _add_one(a):
    a[2, 5] += 1.0


def _plausible_edit(root, rng):  # at module level: the fuzz's child process unpickles it
    import _corruptions as c
    import _soak_dataset as sd

    sd.edit_values(root / sd.DATA[0], "observation.state", _add_one)
    return c.Where((sd.DATA[0],), episode=0, frame=2, key="observation.state")


def test_a_plausible_value_change_is_reported_as_accepted(bench, tmp_path):
    """The fuzz's other half: a change no loader can see (a finite state value replaced by
    another) is accepted -- the digest of what is read differs from the clean one, so it is a
    failure, never 'harmless'."""
    sd, c = bench.sd, bench._corruptions
    clean = sd.write_clean(tmp_path / "clean")
    res = bench.run_case(bench._clean_case("v3.0"), clean, tmp_path, seed=0, index=0, timeout=60)
    digests = {s: res[s]["digest"] for s in ("reader", "sampler")}

    case = c.Case("plausible_state_change", "v3.0", _plausible_edit, quick=False)
    res = bench.run_case(case, clean, tmp_path, seed=0, index=1, timeout=60, clean_digests=digests)
    assert [res[s]["verdict"] for s in ("check", "reader", "sampler")] == ["accepted"] * 3
    assert res["reader"]["digest"] != digests["reader"] and res["sampler"]["digest"] != digests["sampler"]
