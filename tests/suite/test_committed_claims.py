"""docs/claims.md's numbers are those of the committed reports: its generated block is what
``python -m ttp_rl.suite.claims`` makes of docs/suite/report.json (and docs/ablation/ablation.json
once committed)."""

import json
from pathlib import Path

from ttp_rl.suite.claims import BEGIN, END, claims_block

DOCS = Path(__file__).resolve().parents[2] / "docs"


def test_the_claims_are_those_of_the_committed_reports():
    suite = json.loads((DOCS / "suite" / "report.json").read_text())
    ablation_path = DOCS / "ablation" / "ablation.json"
    ablation = json.loads(ablation_path.read_text()) if ablation_path.exists() else None
    text = (DOCS / "claims.md").read_text()
    assert BEGIN in text and END in text, "docs/claims.md has no generated block"
    committed = BEGIN + text.split(BEGIN, 1)[1].split(END, 1)[0] + END + "\n"
    assert committed == claims_block(suite, ablation), (
        "docs/claims.md is stale: rerun python -m ttp_rl.suite.claims --suite "
        "docs/suite/report.json [--ablation docs/ablation/ablation.json] --out docs/claims.md")
