"""``hme report`` on Fetch runs: Table 2 checked against the runs' metrics, every figure, missing columns."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from hme.config.presets import resolve
from hme.experiments.report import write_report
from hme.goals.evaluation import CLASS_NAMES
from hme.train.run_dir import MetricsFile, RunPaths, read_metrics, write_json

PRESETS = ("hme-50", "individual", "social")
EPOCHS = 4


def _write_run(root: Path, preset: str, seed: int, rng: np.random.Generator, social: bool) -> None:
    """A run directory as the runner writes it: config.json and metrics.csv, one row per epoch, with the
    social columns only when the agent can be social (and ``ended/*`` only for HME)."""
    paths = RunPaths(root / preset / f"seed{seed}")
    paths.root.mkdir(parents=True)
    write_json(
        paths.config, {"preset": preset, "kind": "fetch", "seed": seed, "scale": "tiny", "epochs": EPOCHS}
    )
    metrics = MetricsFile(paths.metrics)
    level = {"hme-50": 0.9, "individual": 0.6, "social": 0.8}[preset]
    for epoch in range(EPOCHS + 1):
        progress = epoch / EPOCHS
        row: dict[str, float] = {
            "epoch": epoch,
            "episodes": 240 * epoch,
            "env_steps": 9600 * epoch,
            "updates": 30 * epoch,
            "wall_s": 1.5 * epoch,
            "global_sr": float(level * progress + rng.uniform(0, 0.05)),
            "known_goals": 10 * epoch + seed,
            "stepping_stones": float(3 * epoch + rng.integers(0, 3)),
        }
        row |= {f"sr/{name}": float(rng.uniform(0, progress)) for name in CLASS_NAMES[:5]}
        row |= {f"discovered/{name}": float(epoch * (2 + seed)) for name in ("S3", "S2&S3")}
        if social:
            row["social_fraction"] = 1.0 if preset == "social" else float(rng.uniform(0.05, 0.1))
            row["query_proba"] = float(rng.uniform(0, 1))
            if epoch >= 2:  # a column the trainer adds later in the run
                row |= {"ended/S3": float(5 * epoch), "ended/S2&S3": float(epoch)}
        metrics.append(row)


@pytest.fixture
def fetch_runs(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    for preset in PRESETS:
        for seed in range(3):
            _write_run(tmp_path, preset, seed, rng, social=preset != "individual")
    write_json(tmp_path / "sweep.json", {"presets": list(PRESETS)})
    return tmp_path


def _finals(root: Path, preset: str, column: str) -> np.ndarray:
    return np.array([read_metrics(root / preset / f"seed{s}")[-1].get(column, 0.0) for s in range(3)])


def test_table2_matches_the_metrics_and_welch_tests(fetch_runs: Path) -> None:
    report = write_report(fetch_runs)
    out = report.parent
    table = json.loads((out / "table2.json").read_text())
    assert table["reference"] == "hme-50" and table["alpha"] == 0.05
    markdown = report.read_text()
    for column in ("social_fraction", "global_sr"):
        reference = _finals(fetch_runs, "hme-50", column)
        for preset in PRESETS:
            values = _finals(fetch_runs, preset, column)
            entry = table["rows"][column][preset]
            assert entry["epoch"] == EPOCHS and entry["values"] == pytest.approx(values.tolist())
            assert entry["mean"] == pytest.approx(values.mean())
            assert entry["std"] == pytest.approx(values.std(ddof=1))
            if preset == "hme-50":
                assert entry["p"] is None
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                expected = stats.ttest_ind(values, reference, equal_var=False)
            assert entry["p"] == pytest.approx(expected.pvalue) and entry["t"] == pytest.approx(
                expected.statistic
            )
            assert entry["significant"] == (expected.pvalue < 0.05)
    # individual runs have no social columns: 0 % social episodes, and the page says so
    assert table["rows"]["social_fraction"]["individual"]["values"] == [0.0, 0.0, 0.0]
    assert "No `social_fraction` column (counted as 0 % social episodes): individual seed 0" in markdown
    # the Markdown cells: percentages for the social share, fractions for the SR, p with a star when < 0.05
    social = table["rows"]["social_fraction"]["hme-50"]
    assert f"{100 * social['mean']:.3g} ± {100 * social['std']:.3g}" in markdown
    sr = table["rows"]["global_sr"]["individual"]
    star = "*" if sr["significant"] else ""
    assert f"{sr['mean']:.3g} ± {sr['std']:.3g} (p={sr['p']:.3g}{star})" in markdown
    assert "| % social episodes | " in markdown and "| hme-50 (reference) | individual | social |" in markdown


def test_every_figure_is_written_and_embedded(fetch_runs: Path) -> None:
    report = write_report(fetch_runs, reference="individual")
    out = report.parent
    markdown = report.read_text()
    for figure in (
        "fig2a_global_sr.png",
        "fig2b_stepping_stones.png",
        "fig3_discoveries.png",
        "fig4_sr_per_class.png",
        "fig5_final_counts.png",
    ):
        assert f"]({figure})" in markdown and (out / figure).stat().st_size > 1000, figure
    assert json.loads((out / "table2.json").read_text())["reference"] == "individual"
    # 2-3 block runs cannot hold S4 / S5; Figure 5 counts `ended/*` as soon as a run logs it
    assert "No data for S4, S5" in markdown
    assert "Figure 5 counts `ended/<class>`" in markdown
    for title in ("Fetch: Table 2", "Fetch: Figure 2", "Fetch: Figures 3 and 5", "Fetch: Figure 4"):
        assert f"## {title}" in markdown


def test_runs_without_the_fetch_columns_still_report(tmp_path: Path) -> None:
    paths = RunPaths(tmp_path / "individual" / "seed0")
    paths.root.mkdir(parents=True)
    write_json(paths.config, {"preset": "individual", "kind": "fetch", "seed": 0, "scale": "tiny"})
    metrics = MetricsFile(paths.metrics)
    for epoch in range(3):
        metrics.append({"epoch": epoch, "episodes": 10 * epoch, "known_goals": epoch})
    report = write_report(tmp_path)
    markdown = report.read_text()
    assert "No run has a `global_sr` column yet." in markdown
    assert (
        "Not drawn, no run has the column: `global_sr` (Figure 2a), `stepping_stones` (Figure 2b)" in markdown
    )
    assert "Not drawn: no run has `sr/<class>` columns." in markdown
    assert "No data for S3, S2&S3, S4, S5" in markdown
    table = json.loads((report.parent / "table2.json").read_text())
    assert table["rows"]["global_sr"]["individual"]["mean"] is None
    assert table["rows"]["social_fraction"]["individual"]["mean"] == 0.0
    assert not math.isnan(table["rows"]["social_fraction"]["individual"]["std"])


def _write_maze_run(root: Path, p_percent: int, seed: int) -> None:
    """A maze run directory as the runner writes it (global SR, coverage, per-cell SR)."""
    preset = f"maze-four-rooms-p{p_percent}"
    paths = RunPaths(root / preset / f"seed{seed}")
    paths.root.mkdir(parents=True)
    trainer = {"maze": "four-rooms", "query_probability": p_percent / 100}
    write_json(
        paths.config,
        {"preset": preset, "kind": "maze", "seed": seed, "scale": "tiny", "epochs": 2, "trainer": trainer},
    )
    metrics = MetricsFile(paths.metrics)
    for epoch in range(3):
        cells = {f"sr/cell{k}": float(k <= 9 * epoch) for k in range(1, 41)}
        row = {"epoch": epoch, "episodes": 4000 * epoch, "global_sr": 0.1 * epoch + 0.01 * seed}
        metrics.append(row | {"coverage": 0.2 * epoch, **cells})


def test_a_folder_mixing_fetch_and_maze_runs_is_reported_one_kind_at_a_time(fetch_runs: Path) -> None:
    _write_maze_run(fetch_runs, 0, 0)
    for seed in (0, 1):
        _write_maze_run(fetch_runs, 10, seed)
    with pytest.raises(
        ValueError, match=r"holds runs of 2 kinds.*fetch: hme-50.*--kind fetch or --kind maze"
    ):
        write_report(fetch_runs)
    maze = write_report(fetch_runs, kind="maze")
    assert maze.parent.name == "report-maze"
    markdown = maze.read_text()
    assert "| maze-four-rooms-p0 (reference) |" in markdown and "hme-50" not in markdown
    assert "No t-test is possible: the reference `maze-four-rooms-p0` has a single seed" in markdown
    budget = resolve("maze-four-rooms-p0", "tiny").epochs  # 2 epochs of a preset that runs more: shortened
    assert f"| maze | tiny, shortened (2 of the preset's {budget} epochs) |" in markdown
    other = write_report(fetch_runs, kind="maze", reference="maze-four-rooms-p10").read_text()
    assert "No t-test for `maze-four-rooms-p0`: a single seed" in other
    fetch = write_report(fetch_runs, kind="fetch")
    assert fetch.parent.name == "report-fetch" and "maze" not in fetch.read_text()
    assert "No t-test" not in fetch.read_text()  # 3 seeds each
    with pytest.raises(ValueError, match="no 'ant' runs"):
        write_report(fetch_runs, kind="ant")
