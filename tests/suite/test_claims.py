"""docs/claims.md's generated block: counted verdicts from the reports, regenerated in place
with the notes around it kept."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_report import TASKS, _record, _records  # noqa: E402

from ttp_rl.suite.ablation import build_ablation_report  # noqa: E402
from ttp_rl.suite.claims import BEGIN, END, claims_block, main, update_claims  # noqa: E402
from ttp_rl.suite.report import build_report  # noqa: E402


def _suite():
    recs = _records() + [
        _record("Pick", "blind", 0, [0, 0, 0, 0], steps=300),
        _record("Pick", "blind", 1, [0, 0, 0, 0], steps=300),
        _record("Peel", "blind", 0, [0] * 4, cm=[3.0, 4.0, 5.0, 4.0], steps=300),
        _record("Peel", "blind", 1, [0] * 4, cm=[2.0, 6.0, 4.0, 4.0], steps=300)]
    return build_report(recs, tasks=TASKS, settings={"tasks": list(TASKS), "seeds": [0, 1]})


def _ablation():
    def rec(v, f, s, mpjpe):
        return {"seed": s, "wall_s": 1.0, "result": {"variant": v, "fraction": f, "steps": 6,
                                                      "test": {"mpjpe": mpjpe}}}
    return build_ablation_report([rec("full", 1.0, 0, 20.0), rec("full", 1.0, 1, 21.0),
                                  rec("full", 1.0, 2, 20.5), rec("neither", 1.0, 0, 30.0),
                                  rec("neither", 1.0, 1, 31.0), rec("neither", 1.0, 2, 30.5),
                                  rec("full", 0.1, 0, 40.0), rec("full", 0.1, 1, 44.0)],
                                 settings={})


def test_verdicts_are_counted_from_the_paired_tests():
    block = claims_block(_suite(), _ablation())
    assert block.startswith(BEGIN) and block.rstrip().endswith(END)
    # Pick: ttp 4/8 vs blind 0/8 (4 discordant pairs one way, p = 0.125): no difference; Peel:
    # the same cm on every episode: no difference
    assert ("**As measured:** ttp better than blind in 0 of 4 task splits, no difference in 4"
            in block)
    assert "| Pick | fine-grained | ID | 50% (22-78) | 0% (0-32) | 4 vs 0 discordant, p = 0.125" \
        in block
    assert "the order of the means is full < neither; the paper's order holds" in block
    assert "Not measured: the suite ran without ttp or ttp_scratch" in block
    assert "intervals separate for full < neither" in block
    assert "the error falls with more data" in block


def test_the_block_is_replaced_in_place_and_the_notes_kept(tmp_path):
    out = tmp_path / "claims.md"
    out.write_text("# Claims\n\nA note before.\n\n" + BEGIN + "\nOLD-BLOCK\n" + END + "\n\nA note after.\n")
    suite_json, abl_json = tmp_path / "s.json", tmp_path / "a.json"
    import json

    suite_json.write_text(json.dumps(_suite()))
    abl_json.write_text(json.dumps(_ablation()))
    text = main(["--suite", str(suite_json), "--ablation", str(abl_json), "--out", str(out)])
    assert text == out.read_text() and "OLD-BLOCK" not in text
    assert text.startswith("# Claims\n\nA note before.\n\n" + BEGIN)
    assert text.endswith(END + "\n\nA note after.\n")
    assert update_claims(out, claims_block(_suite(), _ablation())) == text  # idempotent


def test_a_report_of_part_of_the_cells_says_so_in_the_claims():
    suite = _suite()
    suite["settings"]["cells"] = {"total": 9, "finished": 7, "missing": ["Pick/ttp_scratch-seed0",
                                                                        "Peel/ttp-seed0"]}
    ablation = _ablation()
    ablation["settings"]["cells"] = {"total": 21, "finished": 8, "missing": ["no_mpg/data1-seed0"]}
    block = claims_block(suite, ablation)
    assert ("**Incomplete: 7 of 9 cells finished** (a report of the work so far); not yet run: "
            "Pick/ttp_scratch-seed0, Peel/ttp-seed0." in block)
    assert "**Incomplete: 8 of 21 cells finished**" in block
    assert "Incomplete" not in claims_block(_suite(), _ablation())


def test_task_progress_compares_policies_only_over_the_same_tasks():
    """A category mean of one policy over tasks the other has not finished does not compare."""
    suite = _suite()
    recs = [r for r in _records() if not (r["task"] == "Peel" and r["policy"] == "ttp")] + [
        *(_record("Pick", "blind", s, [0, 0, 0, 0], steps=300) for s in (0, 1)),
        *(_record("Peel", "blind", s, [0] * 4, cm=[3.0, 4.0, 5.0, 4.0], steps=300)
          for s in (0, 1))]
    part = build_report(recs, tasks=TASKS, settings={"tasks": list(TASKS), "seeds": [0, 1]})
    assert "not comparable yet: ttp on Pick, blind on Pick, Peel" in claims_block(part, None)
    assert "not comparable yet" not in claims_block(suite, None)  # the same tasks: compared
