"""The runner on a real (small) trainer: run directories, metrics rows, checkpoints, resume, determinism."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

import counter_trainer
from hme.config.presets import resolve
from hme.config.run import ConfigError, build_config
from hme.train.run_dir import (
    CheckpointError,
    MetricsFile,
    RunDirError,
    RunPaths,
    check_free_disk,
    load_checkpoint,
    read_status,
)
from hme.train.runner import evaluate_run, resume_config, run
from hme.train.trainer import register_trainer

TESTS_DIR = Path(__file__).resolve().parent


def rows(run_dir: Path) -> list[dict[str, str]]:
    """metrics.csv rows as stored, without the timing columns."""
    return [
        {k: v for k, v in row.items() if k != "wall_s" and not k.startswith("profile/")}
        for row in MetricsFile(RunPaths(run_dir).metrics).read_raw()
    ]


def test_fresh_run_writes_the_run_directory(tmp_path: Path) -> None:
    config = resolve("counter-bandit", "tiny")
    result = run(config, tmp_path / "run", progress=False)
    paths = result.paths
    assert result.finished and result.epoch == 4
    assert json.loads(paths.config.read_text())["trainer"]["arms"] == 4
    stored = MetricsFile(paths.metrics)
    assert stored.columns[:5] == ["epoch", "episodes", "env_steps", "updates", "wall_s"]
    table = stored.read_raw()
    assert [row["epoch"] for row in table] == ["0", "1", "2", "3", "4"]
    assert [row["episodes"] for row in table] == ["0", "40", "80", "120", "160"]
    assert table[0]["mean_reward"] == "" and table[1]["late_metric"] == "" and table[2]["late_metric"] != ""
    walls = [float(row["wall_s"]) for row in table]
    assert walls == sorted(walls)
    assert sorted(p.name for p in paths.checkpoints.iterdir()) == ["epoch_2.pt", "epoch_4.pt", "latest.pt"]
    assert "replay" in load_checkpoint(paths.latest)["trainer"]
    periodic = load_checkpoint(paths.periodic(2))
    assert "replay" not in periodic["trainer"] and periodic["epoch"] == 2
    assert read_status(paths.root) == {**read_status(paths.root), "epoch": 4, "epochs": 4, "finished": True}
    assert any(paths.tensorboard.glob("events.out.tfevents.*"))
    assert "epoch=4 episodes=160" in paths.log.read_text()
    with pytest.raises(RunDirError, match="already exists and is not empty; resume it with"):
        run(config, paths.root, progress=False)


def test_same_seed_gives_identical_metrics(tmp_path: Path) -> None:
    config = resolve("counter-bandit", "tiny", ["trainer.learner.epsilon=0.5"])
    run(config, tmp_path / "a", progress=False)
    run(config, tmp_path / "b", progress=True)
    run(
        resolve("counter-bandit", "tiny", ["trainer.learner.epsilon=0.5"], seed=1),
        tmp_path / "c",
        progress=False,
    )
    assert rows(tmp_path / "a") == rows(tmp_path / "b")
    assert rows(tmp_path / "a") != rows(tmp_path / "c")


def test_resume_extends_a_run_exactly(tmp_path: Path) -> None:
    full = tmp_path / "full"
    run(resolve("counter-bandit", "tiny", epochs=5), full, progress=False)
    part = tmp_path / "part"
    run(resolve("counter-bandit", "tiny", epochs=2), part, progress=False)
    wall_after_two = float(MetricsFile(RunPaths(part).metrics).read_raw()[-1]["wall_s"])
    # a row written after the last checkpoint (a crash between the two) must be dropped and redone
    MetricsFile(RunPaths(part).metrics).append({"epoch": 3, "episodes": 999, "env_steps": 0, "updates": 0})
    result = run(resume_config(part, epochs=5), part, resume=True, progress=False)
    assert result.epoch == 5 and rows(part) == rows(full)
    assert float(MetricsFile(RunPaths(part).metrics).read_raw()[3]["wall_s"]) > wall_after_two
    assert json.loads(RunPaths(part).config.read_text())["epochs"] == 5
    assert "dropped 1 metrics row(s)" in RunPaths(part).log.read_text()
    again = run(resume_config(part), part, resume=True, progress=False)  # nothing left to do
    assert again.finished and rows(part) == rows(full)


def test_resume_with_a_changed_config_needs_force(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run(resolve("counter-bandit", "tiny", epochs=1), run_dir, progress=False)
    changed = resume_config(run_dir, epochs=2, overrides=["trainer.learner.epsilon=0.9"])
    with pytest.raises(ConfigError, match=r"pass --force.*\n  trainer.learner.epsilon: 0.2 -> 0.9"):
        run(changed, run_dir, resume=True, progress=False)
    assert run(changed, run_dir, resume=True, force=True, progress=False).epoch == 2
    assert json.loads(RunPaths(run_dir).config.read_text())["trainer"]["learner"]["epsilon"] == 0.9
    with pytest.raises(RunDirError, match="not a run directory"):
        run(changed, tmp_path / "absent", resume=True, progress=False)


def test_corrupt_or_missing_checkpoints_give_clear_errors(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run(resolve("counter-bandit", "tiny", epochs=2), run_dir, progress=False)
    paths = RunPaths(run_dir)
    data = paths.latest.read_bytes()
    paths.latest.write_bytes(data[: len(data) // 2])
    config = resume_config(run_dir, epochs=3)
    with pytest.raises(CheckpointError, match=r"latest.pt is corrupt or unreadable"):
        run(config, run_dir, resume=True, progress=False)
    with pytest.raises(CheckpointError, match="is corrupt") as corrupt:
        evaluate_run(run_dir)
    periodic = sorted(p.stem for p in paths.checkpoints.glob("epoch_*.pt"))
    assert periodic and f"--checkpoint {periodic[-1]}" in str(corrupt.value)
    latest_only = tmp_path / "latest-only"
    run(resolve("counter-bandit", "tiny", ["checkpoint_every=0"], epochs=1), latest_only, progress=False)
    RunPaths(latest_only).latest.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="keeps no other checkpoint") as only:
        evaluate_run(latest_only)
    assert "epoch_" not in str(only.value)
    paths.latest.unlink()
    with pytest.raises(CheckpointError, match=r"latest.pt is missing although the run has progressed"):
        run(config, run_dir, resume=True, progress=False)
    with pytest.raises(CheckpointError, match="not enough free disk space"):
        check_free_disk(tmp_path, needed=1 << 60)


def snapshot(directory: Path) -> dict[str, bytes]:
    """Every file under ``directory`` with its bytes."""
    return {
        path.relative_to(directory).as_posix(): path.read_bytes()
        for path in sorted(directory.rglob("*"))
        if path.is_file()
    }


def test_a_refused_resume_writes_nothing(tmp_path: Path) -> None:
    import hme.cli.train_commands  # noqa: F401  (registers the commands)
    from hme.cli.app import app

    run_dir = tmp_path / "run"
    run(resolve("counter-bandit", "tiny", epochs=3), run_dir, progress=False)
    paths, cli = RunPaths(run_dir), CliRunner()
    before = snapshot(run_dir)
    resume = ["train", "--resume", str(run_dir), "--no-progress"]
    fewer = cli.invoke(app, [*resume, "--epochs", "2"])
    assert fewer.exit_code == 2, fewer.output
    assert "it has already done 3 epochs; give --epochs 3 or more" in fewer.output
    assert snapshot(run_dir) == before  # config.json (epochs 3), log, metrics, checkpoints: all untouched
    good = paths.latest.read_bytes()
    paths.latest.write_bytes(good[: len(good) // 2])
    corrupted = snapshot(run_dir)
    corrupt = cli.invoke(app, [*resume, "--epochs", "5"])
    assert corrupt.exit_code == 1 and "latest.pt is corrupt" in corrupt.output
    assert snapshot(run_dir) == corrupted
    paths.latest.write_bytes(good)
    assert snapshot(run_dir) == before
    plain = cli.invoke(app, resume)  # the stored budget is still the run's own: nothing left to do
    assert plain.exit_code == 0, plain.output
    assert "finished at epoch 3" in plain.stdout
    assert "nothing to do: 3 of 3 epochs done; pass --epochs N (more than 3)" in paths.log.read_text()
    extended = cli.invoke(app, [*resume, "--epochs", "4"])
    assert extended.exit_code == 0 and len(rows(run_dir)) == 5


def test_run_killed_before_its_first_checkpoint_restarts(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    config = resolve("counter-bandit", "tiny", epochs=2)
    run(config, run_dir, progress=False)
    reference = rows(run_dir)
    paths = RunPaths(run_dir)
    for path in paths.checkpoints.iterdir():
        path.unlink()
    paths.status.unlink()
    MetricsFile(paths.metrics).truncate_after(0)
    run(config, run_dir, resume=True, progress=False)
    assert rows(run_dir) == reference


def test_sigkill_mid_run_then_resume_matches_uninterrupted(tmp_path: Path) -> None:
    overrides = ["trainer.sleep_s=0.15", "checkpoint_every=1"]
    killed = tmp_path / "killed"
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(TESTS_DIR), os.environ.get("PYTHONPATH", "")]),
        "HME_PLUGINS": "counter_trainer",
    }
    command = [
        sys.executable,
        "-c",
        "from hme.cli import main; main()",
        "train",
        "--preset",
        "counter-bandit",
    ]
    command += ["--scale", "tiny", "--epochs", "8", "--out", str(killed), "--no-progress"]
    command += [item for override in overrides for item in ("--set", override)]
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and process.poll() is None:
            status = read_status(killed) if (killed / "status.json").is_file() else None
            if status is not None and status["epoch"] >= 2:
                break
            time.sleep(0.02)
        assert process.poll() is None, process.stdout.read().decode() if process.stdout else ""
        os.kill(process.pid, signal.SIGKILL)
    finally:
        process.wait(timeout=30)
    assert process.returncode == -signal.SIGKILL
    done_before = read_status(killed)["epoch"]
    assert 2 <= done_before < 8
    run(resume_config(killed), killed, resume=True, progress=False)
    reference = tmp_path / "reference"
    run(resolve("counter-bandit", "tiny", overrides, epochs=8), reference, progress=False)
    assert [row["epoch"] for row in rows(killed)] == [str(e) for e in range(9)]
    assert rows(killed) == rows(reference)


def test_evaluate_run_passes_options_and_saves_results(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run(resolve("counter-bandit", "tiny"), run_dir, progress=False)
    result = evaluate_run(run_dir, {"goals": "all"})
    assert result["epoch"] == 4 and result["checkpoint"] == "latest"
    assert {f"sr/arm{k}" for k in range(4)} <= set(result["metrics"])
    saved = json.loads((run_dir / "evals" / "latest-goals=all.json").read_text())
    assert saved["metrics"] == result["metrics"]
    assert evaluate_run(run_dir, checkpoint="epoch_2")["epoch"] == 2  # periodic: no replay, still evaluates
    with pytest.raises(ValueError, match="unknown evaluation option"):
        evaluate_run(run_dir, {"depth": 3})
    with pytest.raises(ValueError, match="'latest' or 'epoch_<k>'"):
        evaluate_run(run_dir, checkpoint="best")


class _NoUpdatesTrainer(counter_trainer.CounterTrainer):
    def train_epoch(self, epoch: int) -> dict[str, float]:
        metrics = super().train_epoch(epoch)
        del metrics["updates"]
        return metrics


class _OverlappingTrainer(counter_trainer.CounterTrainer):
    def train_epoch(self, epoch: int) -> dict[str, float]:
        return {**super().train_epoch(epoch), "global_sr": 0.0}


class _NotATrainer:
    def __init__(self, config: object, context: object) -> None:
        self.latest_only_state = frozenset()


register_trainer("counter-no-updates", counter_trainer.CounterConfig, _NoUpdatesTrainer)
register_trainer("counter-overlap", counter_trainer.CounterConfig, _OverlappingTrainer)
register_trainer("counter-broken", counter_trainer.CounterConfig, _NotATrainer)


@pytest.mark.parametrize(
    ("kind", "error", "message"),
    [
        ("counter-no-updates", ValueError, "must return the cumulative counters updates"),
        ("counter-overlap", ValueError, "both returned global_sr"),
        ("counter-broken", TypeError, "missing method.*train_epoch"),
    ],
)
def test_trainers_breaking_the_protocol_fail_clearly(
    tmp_path: Path, kind: str, error: type, message: str
) -> None:
    config = build_config({"preset": "adhoc", "kind": kind, "epochs": 1, "trainer": {}})
    with pytest.raises(error, match=message):
        run(config, tmp_path / kind, progress=False)


def test_train_command_runs_refuses_and_resumes(tmp_path: Path) -> None:
    import hme.cli.train_commands  # noqa: F401  (registers the commands)
    from hme.cli.app import app

    cli = CliRunner()
    out = tmp_path / "cli"
    args = ["train", "--preset", "counter-bandit", "--scale", "tiny", "--epochs", "2", "--out", str(out)]
    result = cli.invoke(app, [*args, "--no-progress", "--set", "trainer.arms=3"])
    assert result.exit_code == 0, result.output
    assert "finished at epoch 2" in result.stdout and len(rows(out)) == 3
    refused = cli.invoke(app, [*args, "--no-progress"])
    assert refused.exit_code == 2 and "already exists and is not empty" in refused.output
    extended = cli.invoke(app, ["train", "--resume", str(out), "--epochs", "3", "--no-progress"])
    assert extended.exit_code == 0, extended.output
    assert len(rows(out)) == 4
    changed = cli.invoke(app, ["train", "--resume", str(out), "--set", "trainer.arms=5"])
    assert changed.exit_code == 2 and "trainer.arms: 3 -> 5" in changed.output
    evaluated = cli.invoke(app, ["eval", str(out), "--goals", "all"])
    assert evaluated.exit_code == 0 and "sr/arm2" in evaluated.stdout
    row = MetricsFile(RunPaths(out).metrics).read_raw()[-1]
    default = cli.invoke(app, ["eval", str(out)])  # the run's own draws: the last row's global_sr
    shown = dict(line.split() for line in default.stdout.splitlines() if line.startswith("  "))
    assert default.exit_code == 0 and float(shown["global_sr"]) == float(row["global_sr"])
    seeded = cli.invoke(app, ["eval", str(out), "--seed", "4"])
    assert seeded.exit_code == 0 and "'seed': 4" in seeded.stdout
    help_text = cli.invoke(app, ["eval", "--help"]).stdout
    assert "--seed" in help_text and "metrics.csv row" in " ".join(help_text.split())
    assert torch.get_num_threads() == 1


def test_eval_says_where_it_wrote_and_whether_it_equals_the_row(tmp_path: Path) -> None:
    import csv

    import hme.cli.train_commands  # noqa: F401  (registers the commands)
    from hme.cli.app import app

    run_dir = tmp_path / "run"
    run(resolve("counter-bandit", "tiny"), run_dir, progress=False)  # 4 epochs, epoch_2.pt and epoch_4.pt
    cli, paths = CliRunner(), RunPaths(run_dir)
    latest = cli.invoke(app, ["eval", str(run_dir)])
    assert latest.exit_code == 0, latest.output
    lines = latest.stdout.splitlines()
    count = sum(line.startswith("  ") for line in lines)
    assert lines[-2:] == [
        f"wrote {run_dir / 'evals' / 'latest.json'}",
        f"equals the run's metrics.csv row of epoch 4 ({count} metrics)",
    ]
    assert (run_dir / "evals" / "latest.json").is_file()
    older = cli.invoke(app, ["eval", str(run_dir), "--checkpoint", "epoch_2"])
    assert older.stdout.splitlines()[-1] == f"equals the run's metrics.csv row of epoch 2 ({count} metrics)"
    seeded = cli.invoke(app, ["eval", str(run_dir), "--seed", "4"])
    assert seeded.stdout.splitlines()[-2] == f"wrote {run_dir / 'evals' / 'latest-seed=4.json'}"
    assert "not compared with the run's row of epoch 4: the options change the evaluation" in seeded.stdout
    with paths.metrics.open(newline="") as handle:
        table = list(csv.DictReader(handle))
    table[-1]["global_sr"] = "0.123"  # as if the row came from another machine
    with paths.metrics.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    differs = cli.invoke(app, ["eval", str(run_dir)])
    assert differs.exit_code == 0, differs.output
    assert f"differs from the run's metrics.csv row of epoch 4 in 1 of {count} metrics" in differs.stdout
    assert "global_sr: " in differs.stdout and "(row 0.123)" in differs.stdout


def test_row_differences_compare_metrics_but_not_timings(tmp_path: Path) -> None:
    """A re-evaluation never takes the same wall time as the run's own: profile/* is not a difference."""
    from hme.train.runner import row_differences

    (tmp_path / "metrics.csv").write_text("epoch,global_sr,profile/evaluation\n3,0.5,11.0\n")
    assert row_differences(tmp_path, 3, {"global_sr": 0.5, "profile/evaluation": 23.0}) == []
    assert row_differences(tmp_path, 3, {"global_sr": 0.25, "profile/evaluation": 11.0}) == [
        "global_sr: 0.25 (row 0.5)"
    ]
    assert row_differences(tmp_path, 4, {"global_sr": 0.5}) is None


def test_eval_checkpoint_errors_are_short_and_usage_errors_exit_2(tmp_path: Path) -> None:
    import hme.cli.train_commands  # noqa: F401  (registers the commands)
    from hme.cli.app import app

    run_dir = tmp_path / "run"
    run(resolve("counter-bandit", "tiny"), run_dir, progress=False)
    cli, paths = CliRunner(), RunPaths(run_dir)
    for name, expected in (
        (
            "foo",
            "checkpoint name must be 'latest' or 'epoch_<k>', got 'foo' "
            "(this run has latest, epoch_2, epoch_4)",
        ),
        ("epoch_3", f"{run_dir} has no checkpoint epoch_3 (this run has latest, epoch_2, epoch_4)"),
    ):
        result = cli.invoke(app, ["eval", str(run_dir), "--checkpoint", name])
        assert result.exit_code == 2 and result.output == f"error: {expected}\n", result.output
    data = paths.latest.read_bytes()
    paths.latest.write_bytes(data[: len(data) // 2])
    corrupt = cli.invoke(app, ["eval", str(run_dir)])
    assert corrupt.exit_code == 1
    assert corrupt.output == (
        f"error: checkpoint {paths.latest} is corrupt or unreadable (truncated or damaged); the run cannot "
        "resume from it (restart it in a new directory); hme eval/render can use --checkpoint epoch_4 "
        "(newest of 2 others)\n"
    )
    assert len(corrupt.output) - len(str(paths.latest)) < 200
    assert f"torch.load({paths.latest}) failed: " in paths.log.read_text()  # torch's own words: the log only


def test_every_scale_and_the_maze_epoch_time_are_documented() -> None:
    import hme.cli.train_commands  # noqa: F401  (registers the commands)
    from hme.cli.app import app
    from hme.config.run import SCALES

    root = TESTS_DIR.parent
    text = (root / "docs" / "running.md").read_text()
    section = text.split("## Presets and scales\n", 1)[1].split("\n## ", 1)[0]
    assert all(f"`--scale {scale}`" in section for scale in SCALES), section
    assert "an epoch takes about 10 s on an idle 2-core CPU (benchmarks/results/maze_check.md)" in section
    assert (
        "One run alone on a quiet machine takes about 10 s per epoch"
        in (root / "benchmarks" / "results" / "maze_check.md").read_text()
    )  # the number's source
    shown = " ".join(CliRunner().invoke(app, ["train", "--help"]).stdout.split())
    assert "paper (default; a maze epoch takes about 10 s on an idle 2-core CPU), small (Fetch only" in shown
