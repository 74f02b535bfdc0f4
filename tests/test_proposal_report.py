"""``hme report``'s table of the partner's proposals (:mod:`hme.fetch.proposal_report`): counts per class,
reaches from coplanar starts before or after the proposal, and the delay, checked on hand-written files."""

from __future__ import annotations

import json
from pathlib import Path

from hme.experiments.report import write_report
from hme.fetch.discoveries import DISCOVERY_COLUMNS
from hme.fetch.proposals import PROPOSAL_COLUMNS
from hme.train.run_dir import MetricsFile, RunPaths, write_json


def _run(root: Path, preset: str, seed: int, proposals: list[str] | None, discoveries: list[str]) -> None:
    paths = RunPaths(root / preset / f"seed{seed}")
    paths.root.mkdir(parents=True)
    write_json(paths.config, {"preset": preset, "kind": "fetch", "seed": seed, "trainer": {"n_blocks": 2}})
    metrics = MetricsFile(paths.metrics)
    for epoch in range(3):
        metrics.append({"epoch": epoch, "episodes": 100 * epoch, "env_steps": 5000 * epoch})
    lines = [",".join(DISCOVERY_COLUMNS), *discoveries]
    paths.discoveries.write_text("\n".join(lines) + "\n", encoding="utf-8")
    if proposals is not None:
        paths.proposals.write_text(
            "\n".join([",".join(PROPOSAL_COLUMNS), *proposals]) + "\n", encoding="utf-8"
        )


def test_report_counts_what_was_proposed_and_what_the_agent_reached(tmp_path: Path) -> None:
    _run(
        tmp_path,
        "hme-50",
        0,
        ["1,5,500,100,C1,frontier", "1,9,1000,200,S2,beyond", "1,20,2000,300,S2,beyond"],
        [
            "1,3,300,100,C1,individual,coplanar",  # found alone before the partner proposed it
            "1,24,2500,300,S2,individual,held",  # a held start: not a reach from coplanar
            "2,40,4000,200,S2,beyond,coplanar",  # 3000 env steps after its proposal
        ],
    )
    _run(tmp_path, "hme-50", 1, ["1,8,800,200,S2,beyond"], ["1,18,1800,200,S2,individual,coplanar"])
    _run(tmp_path, "individual", 0, None, ["1,3,300,100,C1,individual,coplanar"])
    report = write_report(tmp_path)
    markdown = report.read_text()
    assert "## Fetch: the partner's proposals" in markdown
    assert "| hme-50 | C1 | 2 | 0.5 (1, 0) | 0.5 (1, 0) | 0 | - |" in markdown
    assert "| hme-50 | S2 | 2 | 1.5 (2, 1) | 1 | 1 | 2e+03 |" in markdown  # median of 3000 and 1000
    section = markdown.split("## Fetch: the partner's proposals")[1].split("\n## ")[0]
    counts = section.split("| configuration |")[0]
    assert "| individual |" not in counts  # the individual agent proposes nothing
    # every run, the individual agent's too, timed on the configurations any partner proposed
    assert "| 200 (S2) | hme-50 | 4e+03 | 1.8e+03 | sooner in 1 of 1 seeds, later in 0; Gehan W=2" in section
    assert "| 200 (S2) | individual | > 1e+04 |  | reference |" in section
    assert "| 100 (C1) | individual | 300 |  | reference |" in section
    assert "300 (S2)" not in section  # proposed, never reached by any run
    data = json.loads((report.parent / "proposals.json").read_text())
    assert [run["seed"] for run in data["runs"]["hme-50"]] == [0, 1]
    assert data["reach"]["200 (S2)"]["individual"]["censored"] == [{"seed": 0, "budget": 10000}]
    first = {item["configuration"]: item for item in data["runs"]["hme-50"][0]["proposed"]}
    assert first[300]["reached_at"] is None and first[200]["reached_at"] == 4000
    assert first[100] == {
        "configuration": 100,
        "class": "C1",
        "kind": "frontier",
        "proposed_at": 500,
        "reached_at": 300,
    }


def test_report_without_proposals_says_so(tmp_path: Path) -> None:
    _run(tmp_path, "individual", 0, None, ["1,3,300,100,C1,individual,coplanar"])
    markdown = write_report(tmp_path).read_text()
    assert "Not drawn: no run has a `proposals.csv` (only runs that ask write one)." in markdown
