"""Sweeps (process pool, skip / resume, custom backends) and the generic report (table, t-tests, figures)."""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

import counter_trainer  # noqa: F401  (registers the counter-bandit presets in this process)
from hme.config.run import from_json_dict
from hme.experiments.report import (
    ReportContext,
    ReportSection,
    find_runs,
    plot_curves,
    register_report_section,
    write_report,
)
from hme.experiments.sweep import JobResult, LocalProcessBackend, RunJob, execute_job, sweep
from hme.train.run_dir import RunPaths, read_metrics
from hme.train.runner import run

PRESETS = ("counter-bandit", "counter-arms-3")


def results_only(rows: list[dict[str, float]]) -> list[dict[str, float]]:
    """Metrics rows without the timing columns (the ones determinism does not cover)."""
    return [{k: v for k, v in row.items() if k != "wall_s" and not k.startswith("profile/")} for row in rows]


class SerialBackend:
    """A backend in this process: the Backend protocol is all a new backend (e.g. Ray) implements."""

    def __init__(self) -> None:
        self.received: list[RunJob] = []

    def run(self, jobs: Sequence[RunJob], on_result: Callable[[JobResult], None]) -> list[JobResult]:
        self.received += jobs
        results = [execute_job(job) for job in jobs]
        for result in results:
            on_result(result)
        return results


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two presets x two seeds, two epochs each: seed 0 by the local process pool (spawned processes),
    then seed 1 by extending the sweep to two seeds in this process (seed 0 is then skipped)."""
    out = tmp_path_factory.mktemp("sweep")
    mp = pytest.MonkeyPatch()
    mp.setenv("HME_PLUGINS", "counter_trainer")
    try:
        spawned = sweep(list(PRESETS), 1, out, scale="tiny", epochs=2, backend=LocalProcessBackend(2))
    finally:
        mp.undo()
    assert [(r.job.preset, r.status) for r in spawned] == [(p, "finished") for p in PRESETS], [
        r.message for r in spawned
    ]
    backend = SerialBackend()
    extended = sweep(list(PRESETS), 2, out, scale="tiny", epochs=2, backend=backend)
    assert [(r.job.preset, r.job.seed, r.status) for r in extended] == [
        (preset, seed, "skipped" if seed == 0 else "finished") for preset in PRESETS for seed in (0, 1)
    ]
    assert [(job.preset, job.seed) for job in backend.received] == [(preset, 1) for preset in PRESETS]
    return out


def test_sweep_runs_each_preset_and_seed_in_its_own_directory(sweep_dir: Path, tmp_path: Path) -> None:
    for preset in PRESETS:
        for seed in (0, 1):
            run_dir = sweep_dir / preset / f"seed{seed}"
            config = from_json_dict(json.loads(RunPaths(run_dir).config.read_text()))
            assert (config.preset, config.seed, config.epochs) == (preset, seed, 2)
            assert [row["epoch"] for row in read_metrics(run_dir)] == [0, 1, 2]
    # a spawned run equals the same run in this process (timing columns aside)
    stored = json.loads((sweep_dir / "counter-arms-3/seed1/config.json").read_text())
    local = run(from_json_dict(stored), tmp_path / "local", progress=False)
    assert results_only(read_metrics(local.paths.root)) == results_only(
        read_metrics(sweep_dir / "counter-arms-3/seed1")
    )
    assert json.loads((sweep_dir / "sweep.json").read_text())["presets"] == list(PRESETS)


def test_rerunning_a_sweep_skips_finished_runs_and_resumes_short_ones(
    sweep_dir: Path, tmp_path: Path
) -> None:
    backend = SerialBackend()
    again = sweep(list(PRESETS), 2, sweep_dir, scale="tiny", epochs=2, backend=backend)
    assert {r.status for r in again} == {"skipped"} and backend.received == []
    conflict = sweep(["counter-bandit"], 1, sweep_dir, scale="tiny", epochs=2, overrides=["trainer.arms=5"])
    assert conflict[0].status == "failed" and "trainer.arms: 4 -> 5" in conflict[0].message
    # an interrupted sweep: one run of a copy stopped after 1 epoch, another never started
    out = tmp_path / "partial"
    config = from_json_dict(json.loads((sweep_dir / "counter-bandit/seed0/config.json").read_text()))
    run(config.model_copy(update={"epochs": 1}), out / "counter-bandit" / "seed0", progress=False)
    backend = SerialBackend()
    results = sweep(["counter-bandit"], 2, out, scale="tiny", epochs=2, backend=backend)
    assert [(r.status, r.message) for r in results] == [("finished", "resumed"), ("finished", "")]
    for seed in (0, 1):
        resumed = results_only(read_metrics(out / f"counter-bandit/seed{seed}"))
        assert resumed == results_only(read_metrics(sweep_dir / f"counter-bandit/seed{seed}"))


def test_report_table_and_figures_match_the_runs_metrics(sweep_dir: Path) -> None:
    seen: list[ReportContext] = []

    def counter_section(context: ReportContext) -> list[ReportSection]:
        seen.append(context)
        path = plot_curves(context.groups, "regret", context.out_dir / "counter_regret.png")
        return [ReportSection("Counter regret", "Regret of the greedy arm.\n", [path])]

    register_report_section("counter", counter_section)
    report = write_report(sweep_dir)
    out = report.parent
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reference"] == "counter-bandit"  # the first preset of the sweep
    for metric in ("global_sr", "known_goals"):
        finals = {
            preset: np.array([read_metrics(sweep_dir / preset / f"seed{s}")[-1][metric] for s in (0, 1)])
            for preset in PRESETS
        }
        for preset, values in finals.items():
            entry = summary["final"][metric][preset]
            assert entry["epoch"] == 2 and entry["values"] == values.tolist()
            assert entry["mean"] == pytest.approx(values.mean()) and entry["std"] == pytest.approx(
                values.std(ddof=1)
            )
        with warnings.catch_warnings():  # identical values within a preset (known_goals): precision note
            warnings.simplefilter("ignore", RuntimeWarning)
            expected = stats.ttest_ind(finals["counter-arms-3"], finals["counter-bandit"], equal_var=False)
        got = summary["final"][metric]["counter-arms-3"]["p"]
        assert (got is None and np.isnan(expected.pvalue)) or got == pytest.approx(expected.pvalue)
    markdown = report.read_text()
    sr = summary["final"]["global_sr"]["counter-bandit"]
    assert f"| counter-bandit (reference) | 2 | 2 | {sr['mean']:.3g} ± {sr['std']:.3g} |" in markdown
    for figure in ("curve_global_sr.png", "curve_known_goals.png", "counter_regret.png"):
        assert f"]({figure})" in markdown and (out / figure).stat().st_size > 1000
    assert "## Counter regret" in markdown and seen[0].reference == "counter-bandit"
    assert len(find_runs(sweep_dir)) == 4  # the report directory is not mistaken for runs
    other = write_report(sweep_dir, reference="counter-arms-3", metrics=["regret"])
    assert json.loads((other.parent / "summary.json").read_text())["final"].keys() == {"regret"}
    with pytest.raises(ValueError, match="reference preset 'hme-50' has no runs"):
        write_report(sweep_dir, reference="hme-50")
    with pytest.raises(ValueError, match=r"metric\(s\) nope appear in no run"):
        write_report(sweep_dir, metrics=["nope"])
