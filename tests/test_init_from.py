"""``hme train --init-from DIR``: a new run starts from another run's networks and normaliser (curriculum)."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest
import torch

from fetch_settings import SMALL_FETCH, comparable_rows, run_whole_and_split
from hme.config.presets import resolve
from hme.config.run import ConfigError
from hme.rl.normalizer import RunningNormalizer, map_object_statistics
from hme.train.run_dir import load_checkpoint, read_metrics
from hme.train.runner import run


def _source(tmp_path: Path) -> Path:
    out = tmp_path / "source"
    run(resolve("individual", "tiny", SMALL_FETCH, seed=1, epochs=1), out, progress=False)
    return out


def _target(source: Path, epochs: int, *extra: str):
    options = [*SMALL_FETCH, "trainer.n_blocks=3", f"init_from={source}", *extra]
    return resolve("individual", "tiny", options, seed=2, epochs=epochs)


def test_a_three_block_run_starts_from_a_two_block_run(tmp_path: Path) -> None:
    source = _source(tmp_path)
    source_state = load_checkpoint(source / "checkpoints" / "latest.pt")["trainer"]
    start = run(_target(source, 0), tmp_path / "start", progress=False)
    first = load_checkpoint(start.paths.latest)["trainer"]["agent"]
    for name in ("actor", "critic", "critic_target"):
        for key, value in source_state["agent"][name].items():
            assert torch.equal(first[name][key], value), (name, key)
    normalizer = first["obs_normalizer"]
    assert normalizer["size"] == 10 + 15 * 3
    assert np.array_equal(normalizer["mean"][:10], source_state["agent"]["obs_normalizer"]["mean"][:10])
    row = read_metrics(start.paths.metrics)[0]
    assert row["env_steps"] == source_state["counters"]["env_steps"] > 0  # the source's steps count
    # the run goes on from there, and resumes from its own checkpoints
    whole, split = run_whole_and_split(lambda epochs: _target(source, epochs), tmp_path)
    rows = read_metrics(whole.paths.metrics)
    assert comparable_rows(read_metrics(split / "metrics.csv")) == comparable_rows(rows)
    assert rows[-1]["env_steps"] > row["env_steps"]


def test_incompatible_sources_are_refused_before_anything_is_written(tmp_path: Path) -> None:
    source = _source(tmp_path)
    out = tmp_path / "refused"
    with pytest.raises(ConfigError, match=r"'hidden': 16.*this run .*'hidden': 32"):
        run(_target(source, 1, "trainer.network.hidden=32"), out, progress=False)
    assert not out.exists()
    with pytest.raises(ConfigError, match="not a run directory"):
        run(_target(tmp_path / "nowhere", 1), out, progress=False)
    (source / "checkpoints" / "latest.pt").unlink()
    with pytest.raises(ConfigError, match="has no checkpoint"):
        run(_target(source, 1), out, progress=False)
    with pytest.raises(ConfigError, match="source is a 'fetch' run, this run is 'maze'"):
        run(resolve("maze-four-rooms-p0", "tiny", [f"init_from={source}"], epochs=1), out, progress=False)
    assert not out.exists()


def test_the_cli_refuses_init_from_with_resume(tmp_path: Path) -> None:
    result = subprocess.run(
        [
            sys.executable,
            "-c",
            "from hme.cli import main; main()",
            "train",
            "--resume",
            str(tmp_path),
            "--init-from",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 2 and "cannot be combined with --resume" in result.stderr


def test_object_statistics_are_pooled_over_objects() -> None:
    rng = np.random.default_rng(0)
    data = rng.normal(size=(500, 4 + 3 * 2)) * np.arange(1, 11) + np.arange(10)
    source = RunningNormalizer(10)
    source.update(data)
    mapped = RunningNormalizer(4 + 3 * 5)
    mapped.load_state_dict(map_object_statistics(source.state_dict(), 4, 3, 2, 5))
    objects = data[:, 4:].reshape(500 * 2, 3)  # every object's values together
    assert np.allclose(mapped.mean[:4], data[:, :4].mean(axis=0), rtol=1e-5)
    assert np.allclose(mapped.mean[4:].reshape(5, 3), objects.mean(axis=0), rtol=1e-5)
    assert np.allclose(mapped.std[4:].reshape(5, 3), objects.std(axis=0), rtol=1e-4)
    with pytest.raises(ValueError, match="3 objects need 13"):
        map_object_statistics(source.state_dict(), 4, 3, 3, 5)


def test_a_sweep_starts_each_seed_from_its_own_source(tmp_path: Path) -> None:
    """``hme sweep --init-from sources/seed{seed}``: seed s of every preset starts from source seed s (the
    sources differ in length, so their env steps tell them apart); a template without ``{seed}`` and a
    missing source are refused before any run starts."""
    from hme.config.run import ConfigError as SweepConfigError
    from hme.experiments.sweep import JobResult, RunJob, execute_job, sweep

    class Serial:
        def run(self, jobs: Sequence[RunJob], on_result: Callable[[JobResult], None]) -> list[JobResult]:
            return [execute_job(job) for job in jobs]

    sources = tmp_path / "sources"
    steps = []
    for seed, epochs in ((0, 1), (1, 2)):
        source = run(
            resolve("individual", "tiny", SMALL_FETCH, seed=seed, epochs=epochs), sources / f"seed{seed}"
        )
        steps.append(read_metrics(source.paths.metrics)[-1]["env_steps"])
    assert steps[0] != steps[1]
    options = [*SMALL_FETCH, "trainer.n_blocks=3"]
    out = tmp_path / "sweep"
    results = sweep(
        ["individual"],
        2,
        out,
        scale="tiny",
        overrides=options,
        epochs=0,
        backend=Serial(),
        init_from=str(sources / "seed{seed}"),
    )
    assert [r.status for r in results] == ["finished", "finished"], [r.message for r in results]
    for seed in (0, 1):
        first = read_metrics(out / "individual" / f"seed{seed}" / "metrics.csv")[0]
        assert first["env_steps"] == steps[seed]
    assert json.loads((out / "sweep.json").read_text())["init_from"] == str(sources / "seed{seed}")
    with pytest.raises(SweepConfigError, match=r"must name each seed's source with \{seed\}"):
        sweep(["individual"], 1, tmp_path / "a", scale="tiny", overrides=options, init_from=str(sources))
    with pytest.raises(SweepConfigError, match="not a run directory"):
        sweep(
            ["individual"],
            3,
            tmp_path / "b",
            scale="tiny",
            overrides=options,
            init_from=str(sources / "seed{seed}"),
        )
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
