"""Every column the trainers write to ``metrics.csv`` is documented in docs/metrics.md, under the trainer
kind it is written for.

Tiny real runs of each trainer kind and condition family (Fetch individual, HME, ACL-VDS, training starts;
mazes with and without the partner, with internalization, with a human partner) collect the columns they
write; each must match a name in the first column of the glossary's tables (``<...>`` and ``*`` stand for
one path segment, so ``sr/<class>`` covers ``sr/C1`` but not ``ended/held/C1``). A meaning that starts with
``Fetch:`` or ``mazes:`` says the column belongs to that kind only, and the runs of the other kind must
not write it.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from fetch_settings import SMALL_FETCH, SMALL_HME
from hme.config.presets import resolve
from hme.train.run_dir import read_metrics
from hme.train.runner import run

DOC = Path(__file__).resolve().parents[1] / "docs" / "metrics.md"
TINY_MAZE = ["trainer.updates_per_cycle=3"]
KIND_TAGS = {"Fetch": "fetch", "mazes": "maze"}


def documented_columns(text: str) -> list[tuple[str, re.Pattern[str], set[str]]]:
    """``(name, pattern, kinds)`` for every backticked name in the first column of the metrics.csv tables
    (the part of the glossary before the discovery log, which documents another file)."""
    glossary = text.split("\n## The discovery log", 1)[0]
    entries = []
    for line in glossary.splitlines():
        if not line.startswith("| `"):
            continue
        cells = [cell.strip() for cell in re.split(r"(?<!\\)\|", line)[1:-1]]
        names, meaning = re.findall(r"`([^`]+)`", cells[0]), cells[1]
        tags = {KIND_TAGS[tag] for tag in re.findall(r"\b(Fetch|mazes):", meaning)}
        kinds = tags if re.match(r"(Fetch|mazes):", meaning) else {"fetch", "maze"}
        for name in names:
            parts = re.split(r"(<[^>]+>|\*)", name)
            regex = "".join("[^/]+" if i % 2 else re.escape(part) for i, part in enumerate(parts))
            entries.append((name, re.compile(regex), kinds))
    return entries


def test_the_glossary_parser_reads_patterns_and_kinds() -> None:
    """The parser itself: a pattern covers one segment per placeholder, and the kind tags are read."""
    text = (
        "| column | meaning |\n|---|---|\n"
        "| `ended/<class>` | Fetch: visits \\| counts |\n"
        "| `profile/*`, `wall_s` | seconds |\n"
        "| `global_sr` | Fetch: mean; mazes: success |\n"
        "| `coverage` | mazes: known cells |\n"
        "\n## The discovery log: `discoveries.csv` (Fetch)\n\n| `episode` | not a metrics.csv column |\n"
    )
    entries = {name: (pattern, kinds) for name, pattern, kinds in documented_columns(text)}
    assert set(entries) == {"ended/<class>", "profile/*", "wall_s", "global_sr", "coverage"}
    ended, kinds = entries["ended/<class>"]
    assert ended.fullmatch("ended/C1") and not ended.fullmatch("ended/held/C1") and kinds == {"fetch"}
    assert entries["profile/*"][0].fullmatch("profile/physics") and entries["wall_s"][1] == {"fetch", "maze"}
    assert entries["global_sr"][1] == {"fetch", "maze"} and entries["coverage"][1] == {"maze"}


RUNS = {
    "fetch-individual": (
        "individual",
        SMALL_FETCH,
        {"social_fraction", "query_proba", "stepping_stones", "lift_rate/coplanar"},
    ),
    "fetch-hme-50-auto-alpha": (
        "hme-50",
        [*SMALL_HME, "trainer.sac.auto_alpha=true"],
        {"aux/competence", "lp/goals", "loss/alpha", "proposed/C1"},
    ),
    "fetch-acl-vds": ("acl-vds", SMALL_HME, {"aux/vds"}),
    "fetch-training-starts": (
        "individual",
        [*SMALL_FETCH, "trainer.starts.held=0.5", "trainer.starts.stack=0.3"],
        {"starts/held", "starts/lowered", "ended/stack/C1", "lift_rate/held", "train_sr/held/S2"},
    ),
    "maze-p100-internalization": (
        "maze-four-rooms-p100",
        [*TINY_MAZE, "trainer.internalization=true"],
        {"beyond_failures", "internalization_episodes", "internalized_goals", "partner/beyond_proposals"},
    ),
    "maze-p0": ("maze-four-rooms-p0", TINY_MAZE, {"partner_active", "social_rollout_fraction", "sr/cell1"}),
    "maze-human-partner": (
        "maze-four-rooms-p10",
        [*TINY_MAZE, "partner.kind=human", "partner.port=0", "partner.max_human_answers=0"],
        {"human_answers", "fallback_answers"},
    ),
}


@pytest.mark.parametrize("name", RUNS)
def test_every_column_a_run_writes_is_documented(name: str, tmp_path: Path) -> None:
    preset, overrides, expected = RUNS[name]
    if "partner.kind=human" in overrides:
        pytest.importorskip("fastapi")
    config = resolve(preset, "tiny", overrides, seed=0, epochs=1)
    run(config, tmp_path / "run", progress=False)
    columns = set().union(*read_metrics(tmp_path / "run" / "metrics.csv"))
    assert expected <= columns, f"the run did not write {sorted(expected - columns)}"
    entries = documented_columns(DOC.read_text(encoding="utf-8"))
    undocumented, wrong_kind = [], []
    for column in sorted(columns):
        matches = [(doc, kinds) for doc, pattern, kinds in entries if pattern.fullmatch(column)]
        if not matches:
            undocumented.append(column)
        elif not any(config.kind in kinds for _, kinds in matches):
            wrong_kind.append(f"{column} (documented as {' / '.join(doc for doc, _ in matches)})")
    assert not undocumented, f"{name} writes columns docs/metrics.md does not document: {undocumented}"
    assert not wrong_kind, f"docs/metrics.md says these {name} columns are not {config.kind}'s: {wrong_kind}"
