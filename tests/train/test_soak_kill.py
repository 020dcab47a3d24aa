"""The kill soak's short version (benchmarks/soak_kill.py --quick): pre-training, the embedded
dataset's generation and demo collection killed with SIGKILL at seeded moments (inside checkpoint
writes too) and resumed; every artefact under a trusted name stays whole and the results equal
the uninterrupted ones bit for bit."""

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
@pytest.mark.sim
def test_kill_soak_quick(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import soak_kill

    result = soak_kill.main(["--quick", "--workdir", str(tmp_path)])
    pre = result["pretrain"]
    assert pre["kills"] >= 3 and pre["resumes"] >= 1
    assert pre["corrupt_artefacts"] == [] and pre["crashes"] == [] and pre["unequal"] == []
    assert pre["bit_equal"]
    for part in ("dataset", "demos"):
        assert result[part]["kills"] >= 1, part
        assert result[part]["corrupt_artefacts"] == [] and result[part]["equal"], result[part]
        assert result[part]["debris_max"] <= 1, part  # killed writers' staging is swept
    assert result["all_equal"] and result["corrupt_artefacts"] == 0
