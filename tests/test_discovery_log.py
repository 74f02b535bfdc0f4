"""``discoveries.csv``: first stable reaches logged with their episode, env step, class and source, in
tiny real Fetch runs (matching the goal memory and the metrics, unchanged by resume), and the time to
first discovery of ``hme report`` checked against a hand computation."""

from __future__ import annotations

import csv
import itertools
import json
import logging
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from fetch_settings import SMALL_FETCH, SMALL_HME, comparable_rows
from hme.agent.goal_memory import GoalMemory
from hme.config.presets import resolve
from hme.experiments.report import write_report
from hme.fetch.discoveries import DISCOVERY_COLUMNS, SOURCES, read_discoveries
from hme.fetch.event_times import first_reach, trailing_mean
from hme.goals.evaluation import CLASS_NAMES, classify_codes
from hme.semantics.configuration import pack_configurations
from hme.train.run_dir import MetricsFile, RunPaths, load_checkpoint, read_metrics, write_json
from hme.train.runner import resume_config, run

FAR, CLOSE, STACK = (
    np.array(c, dtype=np.int8) for c in ([-1, -1, -1, 1, 1], [1, -1, -1, 1, 1], [1, 1, -1, -1, 1])
)
"""Three 2-block configurations: blocks apart (no class), close (C1), block 0 on block 1 (S2)."""


def _keys(*configurations: np.ndarray) -> list[int]:
    return pack_configurations(np.stack(configurations)).tolist()


def _header(path: Path) -> list[str]:
    with path.open(newline="", encoding="utf-8") as handle:
        return next(csv.reader(handle))


# ------------------------------------------------------------------------------------------- units
def test_first_reaches_counts_internalized_goals_and_repeats_once() -> None:
    far, close, stack = _keys(FAR, CLOSE, STACK)
    memory = GoalMemory(5)
    memory.add_reached([far], FAR[None])
    memory.internalize([stack], STACK[None])  # told, never reached
    keys = [far, close, stack, close, stack]
    first = memory.first_reaches(keys)
    np.testing.assert_array_equal(first, [False, True, True, False, False])
    # add_reached alone would miss the told goal: it is known already
    new = memory.add_reached(keys, np.stack([FAR, CLOSE, STACK, CLOSE, STACK]))
    np.testing.assert_array_equal(new, [False, True, False, False, False])
    assert not memory.first_reaches(keys).any()


def test_runner_numbers_episodes_in_start_order() -> None:
    """With a still arm every rollout fails, so every world starts an episode at every rollout: world w's
    episode at rollout r is ``episodes_so_far + r * K + w + 1``, all individual."""
    from hme.agent.semantic_graph import SemanticGraph
    from hme.envs.vector import FetchManipulateVectorEnv
    from hme.fetch.episodes import EpisodeRunner, PlannerSettings, Profile
    from hme.fetch.social import INDIVIDUAL

    memory = GoalMemory(5)
    memory.add_reached(_keys(STACK), STACK[None])
    env = FetchManipulateVectorEnv(3, n_blocks=2, num_threads=1)
    still = lambda obs, achieved, goal: np.zeros((obs.shape[0], 4), dtype=np.float32)  # noqa: E731
    runner = EpisodeRunner(env, 10, 5, PlannerSettings("direct", 0.0, 5, 10), "always")
    batches: list = []
    runner.collect(
        2, still, memory, SemanticGraph(), np.random.default_rng(0), batches.append, Profile(), None, 7
    )
    env.close()
    for r, batch in enumerate(batches):
        np.testing.assert_array_equal(batch.episode, 7 + r * 3 + np.arange(1, 4))
        np.testing.assert_array_equal(batch.phase, [INDIVIDUAL] * 3)


def test_store_logs_each_first_reach_with_its_source(tmp_path: Path) -> None:
    """The trainer's bookkeeping of one batched rollout: a row per configuration first reached stably, named
    by the world's phase (a consolidation goal when the partner proposes a reached one), none for repeats."""
    from hme.envs.fetch_core import observation_dim
    from hme.fetch.episodes import RolloutBatch
    from hme.fetch.social import BEYOND, CONSOLIDATION, FRONTIER, INDIVIDUAL
    from hme.fetch.trainer import FetchTrainer
    from hme.train.trainer import TrainerContext

    config = resolve("hme-50", "tiny", SMALL_HME, seed=0, epochs=1)
    paths = RunPaths(tmp_path)
    trainer = FetchTrainer(config, TrainerContext(paths, logging.getLogger("test"), "cpu"))
    try:
        far, close, stack = _keys(FAR, CLOSE, STACK)
        trainer.memory.internalize([stack], STACK[None])
        assert trainer.social.beyond_phase(stack) == BEYOND  # told, not reached yet
        horizon, obs_dim = trainer.settings.rollout_length, observation_dim(2)

        def batch(configurations: list[np.ndarray], phase: list[int], episode: list[int]) -> RolloutBatch:
            k = len(configurations)
            achieved = np.repeat(np.stack(configurations)[:, None], horizon + 1, axis=1)
            return RolloutBatch(
                np.zeros((k, horizon + 1, obs_dim), dtype=np.float32),
                achieved,
                np.stack(configurations),
                np.zeros((k, horizon, 4), dtype=np.float32),
                success=np.ones(k, dtype=bool),
                stable=np.array([True] * (k - 1) + [False]),  # the last world is not stable
                first_success_step=np.ones(k, dtype=np.int64),
                phase=np.array(phase, dtype=np.int8),
                episode=np.array(episode, dtype=np.int64),
            )

        trainer.counters["env_steps"] = 1000
        trainer.store(batch([FAR, STACK, FAR, CLOSE], [INDIVIDUAL, BEYOND, FRONTIER, FRONTIER], [5, 6, 7, 8]))
        trainer.store(batch([STACK, CLOSE], [FRONTIER, INDIVIDUAL], [9, 10]))  # a repeat; close not stable
        assert trainer.social.beyond_phase(stack) == CONSOLIDATION  # reached now
        trainer._warming_up = True
        trainer.store(batch([CLOSE, FAR], [INDIVIDUAL, INDIVIDUAL], [11, 12]))
        assert trainer.discoveries.flush(3) == 3
    finally:
        trainer.close()
    rows = read_discoveries(paths.discoveries)
    assert _header(paths.discoveries) == list(DISCOVERY_COLUMNS)
    assert [(r.epoch, r.episode, r.configuration, r.label, r.source) for r in rows] == [
        (3, 5, far, "other", "individual"),
        (3, 6, stack, "S2", "beyond"),
        (3, 11, close, "C1", "warmup"),
    ]
    # env steps: 1000 before the cycle, then each batched rollout adds its worlds x horizon steps
    assert [r.env_step for r in rows] == [1000 + 4 * horizon, 1000 + 4 * horizon, 1000 + 8 * horizon]


# ------------------------------------------------------------------------------------------- runs
def test_tiny_run_log_matches_the_goal_memory_and_the_metrics(tmp_path: Path) -> None:
    result = run(
        resolve("individual", "tiny", SMALL_FETCH, seed=3, epochs=2), tmp_path / "run", progress=False
    )
    paths = result.paths
    assert _header(paths.discoveries) == list(DISCOVERY_COLUMNS)
    rows = read_discoveries(paths.discoveries)
    assert rows, "the warm-up reaches at least its start configurations"
    codes = [row.configuration for row in rows]
    assert len(set(codes)) == len(codes)
    memory = load_checkpoint(paths.latest)["trainer"]["memory"]
    reached = {key for key, hit in zip(memory["keys"], memory["reached"], strict=True) if hit}
    assert set(codes) == reached
    labels = classify_codes(np.array(codes), 2).tolist()
    assert [row.label for row in rows] == [CLASS_NAMES[i] if i >= 0 else "other" for i in labels]
    assert {row.source for row in rows} <= set(SOURCES)
    assert [row.env_step for row in rows] == sorted(row.env_step for row in rows)
    metrics = read_metrics(paths.metrics)
    for before, row in itertools.pairwise(metrics):
        epoch = int(row["epoch"])
        upto = [r for r in rows if r.epoch <= epoch]
        assert row["known_goals"] == len(upto)  # no internalization: known goals are reached ones
        for name in ("C1", "S2"):
            assert row[f"discovered/{name}"] == sum(r.label == name for r in upto)
        these = [r for r in rows if r.epoch == epoch]
        assert all(before["env_steps"] < r.env_step <= row["env_steps"] for r in these)
        assert all(before["episodes"] < r.episode <= row["episodes"] for r in these)
    for r in rows:
        assert (r.source == "warmup") == (r.episode <= metrics[1]["warmup_episodes"])


def test_resume_after_a_crash_gives_the_file_of_an_uninterrupted_run(tmp_path: Path) -> None:
    """A social run killed after epoch 2's rows were written but before its checkpoint: resuming drops them
    (and a stray row), recomputes them, and the file equals the uninterrupted run's byte for byte."""

    def config(epochs: int):
        return resolve("social", "tiny", SMALL_HME, seed=3, epochs=epochs)

    whole = run(config(2), tmp_path / "whole", progress=False).paths
    split = RunPaths(tmp_path / "split")
    run(config(1), split.root, progress=False)
    saved = tmp_path / "saved"
    saved.mkdir()
    shutil.copy(split.latest, saved / "latest.pt")
    shutil.copy(split.status, saved / "status.json")
    run(resume_config(split.root, epochs=2), split.root, resume=True, progress=False)
    shutil.copy(saved / "latest.pt", split.latest)  # the crash: epoch 2 written, its checkpoint not
    shutil.copy(saved / "status.json", split.status)
    MetricsFile(split.discoveries).append(
        {
            "epoch": 2,
            "episode": 1,
            "env_step": 1,
            "configuration": 0,
            "class": "other",
            "source": "individual",
        }
    )
    run(resume_config(split.root, epochs=2), split.root, resume=True, progress=False)
    assert split.discoveries.read_bytes() == whole.discoveries.read_bytes()
    assert comparable_rows(read_metrics(split.metrics)) == comparable_rows(read_metrics(whole.metrics))
    rows = read_discoveries(whole.discoveries)
    memory = load_checkpoint(whole.latest)["trainer"]["memory"]
    reached = {key for key, hit in zip(memory["keys"], memory["reached"], strict=True) if hit}
    assert {row.configuration for row in rows} == reached and len(rows) == len(reached)
    last = read_metrics(whole.metrics)[-1]
    assert last["known_goals"] - last["internalized_goals"] <= len(rows) <= last["known_goals"]
    for name in ("C1", "S2"):
        assert last[f"discovered/{name}"] == sum(row.label == name for row in rows)


# ------------------------------------------------------------------------------------------- report
FIRST_STEPS = {
    # preset -> seed -> {class: env step of the first discovery}; later rows of a class must not count
    "individual": {0: {"C1": 100, "S2": 5000}, 1: {"C1": 300, "S2": 9000}, 2: {"C1": 200, "S2": 7000}},
    "hme-50": {0: {"C1": 100, "S2": 2000, "S3": 40000}, 1: {"C1": 150, "S2": 2600}, 2: {"C1": 120}},
}


def _write_run(root: Path, preset: str, seed: int, first: dict[str, int] | None) -> None:
    """A Fetch run directory: config.json, metrics.csv and (unless ``first`` is None) discoveries.csv
    written as plain CSV text, with a later second discovery of each class and an ``other`` row."""
    paths = RunPaths(root / preset / f"seed{seed}")
    paths.root.mkdir(parents=True)
    config = {"preset": preset, "kind": "fetch", "seed": seed, "scale": "small", "trainer": {"n_blocks": 3}}
    write_json(paths.config, config)
    metrics = MetricsFile(paths.metrics)
    for epoch in range(3):
        metrics.append(
            {"epoch": epoch, "episodes": 100 * epoch, "env_steps": 50000 * epoch, "known_goals": epoch}
        )
    if first is None:
        return
    lines = [",".join(DISCOVERY_COLUMNS), "1,1,24,3,other,warmup"]
    rows = [(step, label) for label, step in first.items()] + [
        (step + 10, label) for label, step in first.items()
    ]
    for code, (step, label) in enumerate(sorted(rows), start=100):
        lines.append(f"{1 + step // 50000},{step // 100},{step},{code},{label},individual")
    paths.discoveries.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _welch_by_hand(a: list[float], b: list[float]) -> tuple[float, float]:
    va, vb = np.var(a, ddof=1) / len(a), np.var(b, ddof=1) / len(b)
    t = (np.mean(a) - np.mean(b)) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    return float(t), float(2 * stats.t.sf(abs(t), df))


def test_report_time_to_first_discovery(tmp_path: Path) -> None:
    for preset, seeds in FIRST_STEPS.items():
        for seed, first in seeds.items():
            _write_run(tmp_path, preset, seed, first)
    _write_run(tmp_path, "hme-50", 3, None)  # a run written before the log existed
    write_json(tmp_path / "sweep.json", {"presets": ["hme-50", "individual"]})  # report reference: hme-50
    report = write_report(tmp_path)
    out = report.parent
    markdown = report.read_text()
    data = json.loads((out / "time_to_discovery.json").read_text())
    assert data["reference"] == "individual"  # the discoveries are tested against the individual agent
    rows = data["rows"]
    assert list(rows) == ["C1", "C2", "C3", "S2", "S3", "P3", "other"]  # the 3-block classes, then other
    c1_individual, c1_hme = [100, 300, 200], [100, 150, 120]
    assert rows["C1"]["individual"]["values"] == c1_individual and rows["C1"]["hme-50"]["seeds"] == [0, 1, 2]
    assert rows["C1"]["hme-50"]["mean"] == pytest.approx(np.mean(c1_hme))
    assert rows["C1"]["hme-50"]["std"] == pytest.approx(np.std(c1_hme, ddof=1))
    t, p = _welch_by_hand(c1_hme, c1_individual)
    assert rows["C1"]["hme-50"]["t"] == pytest.approx(t) and rows["C1"]["hme-50"]["p"] == pytest.approx(p)
    s2_individual, s2_hme = [5000, 9000, 7000], [2000, 2600]
    t, p = _welch_by_hand(s2_hme, s2_individual)
    assert rows["S2"]["hme-50"]["p"] == pytest.approx(p) and rows["S2"]["hme-50"]["reached"] == 2
    assert rows["S2"]["hme-50"]["runs"] == 3  # the run without discoveries.csv is left out
    # one seed discovered S3, none of individual's: no test, no invented numbers
    assert rows["S3"]["hme-50"]["values"] == [40000] and rows["S3"]["hme-50"]["p"] is None
    assert rows["S3"]["individual"]["reached"] == 0 and rows["S3"]["individual"]["mean"] is None
    assert rows["other"]["individual"]["values"] == [24, 24, 24]
    # the Markdown table
    assert "| class | hme-50 | individual (reference) |" in markdown
    assert f"| S2 | {np.mean(s2_hme):.3g} ± {np.std(s2_hme, ddof=1):.3g} (2/3, p={p:.3g}" in markdown
    assert "| S3 | 4e+04 (1/3) | not discovered (0/3) |" in markdown
    assert "| C2 | not discovered (0/3) | not discovered (0/3) |" in markdown
    assert "No `discoveries.csv` (left out): hme-50 seed 3." in markdown
    # runs that never got there count as "> budget" (their last row: 100 000 env steps), seed by seed
    assert rows["S2"]["hme-50"]["censored"] == [{"seed": 2, "budget": 100000}]
    assert rows["S2"]["hme-50"]["by_seed"] == {"sooner": 2, "later": 1, "undetermined": 0}
    # Gehan: 2000 and 2600 are before all three of individual's (+6), the censored seed after them (-3)
    assert rows["S2"]["hme-50"]["gehan"]["statistic"] == 3
    assert rows["S3"]["individual"]["censored"] == [{"seed": s, "budget": 100000} for s in range(3)]
    assert rows["S3"]["hme-50"]["by_seed"] == {"sooner": 1, "later": 0, "undetermined": 2}
    assert (
        rows["S3"]["hme-50"]["gehan"]["statistic"] == 3 and rows["S3"]["hme-50"]["gehan"]["p_sooner"] == 0.5
    )
    assert (
        "| S2 | hme-50 | 2e+03 | 2.6e+03 | > 1e+05 | sooner in 2 of 3 seeds, later in 1; Gehan W=3"
        in markdown
    )
    assert "| S3 | individual | > 1e+05 | > 1e+05 | > 1e+05 | reference |" in markdown
    assert "| C2 | hme-50 |" not in markdown  # no run got to C2: no seed row
    assert "](fig_time_to_discovery.png)" in markdown
    assert (out / "fig_time_to_discovery.png").stat().st_size > 1000


def test_only_coplanar_starts_discover(tmp_path: Path) -> None:
    """A held or stacked start that ends in S2 does not make S2 discovered: the report counts the episodes
    that start as the evaluation does."""
    paths = RunPaths(tmp_path / "individual" / "seed0")
    paths.root.mkdir(parents=True)
    write_json(paths.config, {"preset": "individual", "kind": "fetch", "seed": 0, "trainer": {"n_blocks": 2}})
    metrics = MetricsFile(paths.metrics)
    for epoch in range(3):
        metrics.append({"epoch": epoch, "episodes": 100 * epoch, "env_steps": 50000 * epoch})
    lines = [
        ",".join(DISCOVERY_COLUMNS),
        "1,2,160,3,C1,warmup,held",
        "1,9,720,22,S2,individual,held",
        "1,14,1040,21,S2,individual,stack",
        "1,30,2400,19,C1,individual,coplanar",
        "2,700,60000,22,S2,individual,coplanar",
    ]
    paths.discoveries.write_text("\n".join(lines) + "\n", encoding="utf-8")
    rows = json.loads((write_report(tmp_path).parent / "time_to_discovery.json").read_text())["rows"]
    assert rows["C1"]["individual"]["values"] == [2400]
    assert rows["S2"]["individual"]["values"] == [60000]


def test_times_count_from_the_start_of_a_run_initialised_from_another(tmp_path: Path) -> None:
    """A run started ``--init-from`` a source counts the source's env steps in its rows; its times to an
    event and its budget count from its own start (the epoch-0 row), so seeds with sources of other lengths
    compare. Without an epoch-0 row nothing is subtracted."""
    starts = {0: 500_000, 1: 700_000}
    for seed, start in starts.items():
        paths = RunPaths(tmp_path / "individual" / f"seed{seed}")
        paths.root.mkdir(parents=True)
        config = {"preset": "individual", "kind": "fetch", "seed": seed, "init_from": f"/src/seed{seed}"}
        write_json(paths.config, config | {"trainer": {"n_blocks": 3}})
        metrics = MetricsFile(paths.metrics)
        for epoch in range(3):
            metrics.append({"epoch": epoch, "episodes": 100 * epoch, "env_steps": start + 50000 * epoch})
        lines = [",".join(DISCOVERY_COLUMNS), f"1,30,{start + 2400 * (seed + 1)},19,C1,individual,coplanar"]
        paths.discoveries.write_text("\n".join(lines) + "\n", encoding="utf-8")
    rows = json.loads((write_report(tmp_path).parent / "time_to_discovery.json").read_text())["rows"]
    assert rows["C1"]["individual"]["values"] == [2400, 4800]
    assert rows["S2"]["individual"]["censored"] == [
        {"seed": 0, "budget": 100000},
        {"seed": 1, "budget": 100000},
    ]
    # the same run without its epoch-0 row (eval_at_start off): its steps are left as logged
    paths = RunPaths(tmp_path / "individual" / "seed1")
    kept = [row for row in read_metrics(paths.metrics) if row["epoch"] > 0]
    paths.metrics.unlink()
    for row in kept:
        MetricsFile(paths.metrics).append({key: int(value) for key, value in row.items()})
    rows = json.loads((write_report(tmp_path).parent / "time_to_discovery.json").read_text())["rows"]
    assert rows["C1"]["individual"]["values"] == [2400, 704800]


# ------------------------------------------------------------------------------- time to competence
def test_first_reach_uses_the_trailing_mean_of_three_finite_rows() -> None:
    steps = np.arange(1, 8) * 1000
    values = np.array([0.9, 0.0, 0.0, 0.6, 0.6, math.nan, 0.3])
    # trailing means: 0.9 (one row), 0.45, 0.3, 0.2, 0.4, (NaN skipped) 0.4, 0.5
    assert first_reach(steps, values, 0.9) == 1000  # fewer rows at the start
    assert first_reach(steps[1:], values[1:], 0.5) == 7000  # the NaN row is not a row
    assert first_reach(steps[1:], values[1:], 0.51) is None
    assert first_reach(steps, np.full(7, math.nan), 0.1) is None


def test_trailing_mean_is_the_curve_first_reach_reads() -> None:
    values = np.array([0.9, 0.0, 0.0, 0.6, 0.6])
    np.testing.assert_allclose(trailing_mean(values), [0.9, 0.45, 0.3, 0.2, 0.4])
    np.testing.assert_allclose(trailing_mean(values, window=1), values)
    assert trailing_mean(np.zeros(0)).shape == (0,)


SR_ROWS = {
    # preset -> seed -> sr_nontrivial/S2 per evaluation row (rows at 0, 50k, 100k, 150k, 200k env steps)
    "individual": {0: [0, 0, 0.2, 0.4, 0.5], 1: [0, 0.1, 0.1, 0.1, 0.2], 2: [0, 0.6, 0.6, 0.6, 0.9]},
    "hme-50": {0: [0, 0.5, 0.7, 0.8, 0.9], 1: [0, 0.8, 0.7, 0.9, 0.9], 2: [0, 0.3, 0.9, 0.9, 1.0]},
}


def test_report_time_to_competence(tmp_path: Path) -> None:
    for preset, seeds in SR_ROWS.items():
        for seed, values in seeds.items():
            paths = RunPaths(tmp_path / preset / f"seed{seed}")
            paths.root.mkdir(parents=True)
            config = {"preset": preset, "kind": "fetch", "seed": seed, "trainer": {"n_blocks": 2}}
            write_json(paths.config, config)
            metrics = MetricsFile(paths.metrics)
            for epoch, value in enumerate(values):
                row = {"epoch": epoch, "episodes": 100 * epoch, "env_steps": 50000 * epoch}
                metrics.append(row | {"sr_nontrivial/C1": 1.0, "sr_nontrivial/S2": value})
    report = write_report(tmp_path)
    rows = json.loads((report.parent / "time_to_competence.json").read_text())["rows"]
    assert list(rows) == ["C1", "S2"]
    # trailing 3-row means of S2: individual s0 never >= 0.5 (0.367 last), s1 never, s2 at 150k (0.6)
    assert rows["S2"]["individual"]["values"] == [150000] and rows["S2"]["individual"]["runs"] == 3
    assert rows["S2"]["hme-50"]["values"] == [150000, 100000, 150000]  # s0: (0.5+0.7+0.8)/3
    assert rows["S2"]["hme-50"]["p"] is None  # the reference has one seed that got there: no test
    assert rows["C1"]["hme-50"]["values"] == [0, 0, 0]
    markdown = report.read_text()
    assert "## Fetch: time to competence (sr_nontrivial >= 0.5)" in markdown
    assert "| S2 | 1.33e+05 ± 2.89e+04 (3/3) | 1.5e+05 (1/3) |" in markdown
    assert (report.parent / "fig_time_to_competence.png").stat().st_size > 1000
