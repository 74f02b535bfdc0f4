"""What a run's replay holds and what its training batches teach, per evaluation class of the goals.

``python benchmarks/probe_replay.py RUN_DIR [RUN_DIR ...] --batches 200 --out PREFIX``

Each run (copied first, as in ``probe_grasp.py``) is loaded from its latest checkpoint, replay included.
The probe counts the stored rollouts by the class of the configuration they ended in and of any
configuration they passed through, then draws batches with the run's own hindsight sampler (strategy,
relabel ratio, reward) twice: with rollouts drawn uniformly over stored transitions (plain replay) and
stratified by the class each rollout ended in (``trainer.replay.stratified``, uniform over classes), from
the same seed, without training. Per class of the relabelled goal: its share of the batch, the transitions
that reach it at that step (``her/positives_per_batch``'s count: satisfied after the step, not before),
and the share of the batch from rollouts that ended in that class. It tells, before any run, how much a
stratified draw would change what the learner sees of a rare outcome such as a stack.
Writes ``PREFIX.json`` and ``PREFIX.md``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hme.fetch.diagnostics import positives_by_class
from hme.fetch.trainer import stratified_rollouts
from hme.goals.evaluation import CLASS_NAMES, class_names, classify
from hme.rl.her import goal_statistics
from probe_grasp import loaded_copy, metrics_row, probe_parser, run_identity, table_header, write_report

DRAWS = ("uniform", "stratified")


def class_ids(configurations: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    """Index into ``names + ("none",)`` of each configuration of a (..., D) array."""
    position = np.full(len(CLASS_NAMES) + 1, len(names), dtype=np.int64)
    position[[CLASS_NAMES.index(name) for name in names]] = np.arange(len(names))
    ids = classify(configurations).astype(np.int64)
    return position[np.where(ids < 0, len(CLASS_NAMES), ids)]


def stored_rollouts(replay: Any, names: tuple[str, ...]) -> dict[str, dict[str, int]]:
    """Stored rollouts per class: ended in it, and passed through it at some step (start excluded)."""
    achieved = replay.arrays().achieved[: replay.size]
    final = class_ids(achieved[:, -1], names)
    visited = class_ids(achieved[:, 1:], names)
    labels = (*names, "none")
    return {
        label: {
            "ended": int((final == index).sum()),
            "passed": int((visited == index).any(axis=1).sum()),
        }
        for index, label in enumerate(labels)
    }


def batch_contents(
    trainer: Any, draw: str, batches: int, batch_size: int, seed: int, names: tuple[str, ...]
) -> dict[str, dict[str, float]]:
    """Means per batch and class of the relabelled goal: share, positives, rollouts ending in the class."""
    sampler = trainer.sampler
    saved = sampler.rollouts
    if draw == "stratified":
        strata = stratified_rollouts(trainer.replay, trainer.settings)
        strata.refresh()
        sampler.rollouts = strata
    else:
        sampler.rollouts = None
    rng = np.random.default_rng(seed)
    n_blocks = int(trainer.settings.n_blocks)
    labels = (*names, "none")
    share = np.zeros(len(labels))
    positives = np.zeros(len(labels))
    ended = np.zeros(len(labels))
    try:
        for _ in range(batches):
            batch = sampler.sample(trainer.replay, batch_size, rng)
            goal_class = class_ids(batch.goal, names)
            final_class = class_ids(batch.final_achieved, names)
            by_class = positives_by_class(batch.achieved, batch.next_achieved, batch.goal, n_blocks)
            in_class = [by_class[f"her/positives_per_batch/{name}"] for name in names]
            unclassed = goal_statistics(batch)["her/positives_per_batch"] - sum(in_class)
            share += np.bincount(goal_class, minlength=len(labels)) / batch_size
            positives += np.array([*in_class, unclassed])
            ended += np.bincount(final_class, minlength=len(labels)) / batch_size
    finally:
        sampler.rollouts = saved
    return {
        label: {
            "goal_share": float(share[i] / batches),
            "positives_per_batch": float(positives[i] / batches),
            "from_rollouts_ending_in_it": float(ended[i] / batches),
        }
        for i, label in enumerate(labels)
    }


def probe_run(run_dir: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Copy, load and probe one run."""
    with loaded_copy(run_dir) as (run, rows):
        trainer: Any = run.trainer
        names = class_names(int(trainer.settings.n_blocks))
        row = metrics_row(rows, run.epoch)
        batch_size = args.batch_size or int(trainer.agent.config.batch_size)
        stored = stored_rollouts(trainer.replay, names)
        draws = {}
        for draw in DRAWS:
            began = time.perf_counter()
            draws[draw] = batch_contents(trainer, draw, args.batches, batch_size, args.seed, names)
            summary = ", ".join(
                f"{label} {numbers['goal_share']:.3f} / {numbers['positives_per_batch']:.1f}"
                for label, numbers in draws[draw].items()
            )
            print(
                f"  {run_dir.name}: {draw}: goal share / positives: {summary} "
                f"({time.perf_counter() - began:.0f} s)",
                flush=True,
            )
        sampler = trainer.sampler
        return {
            **run_identity(run_dir, run.epoch, row),
            "her": {
                "strategy": str(getattr(sampler.strategy, "value", sampler.strategy)),
                "relabel_probability": float(sampler.relabel_probability),
                "reward": str(getattr(sampler.reward_kind, "value", sampler.reward_kind)),
            },
            "run_draws_stratified": sampler.rollouts is not None,
            "batch_size": batch_size,
            "rollouts_stored": int(trainer.replay.size),
            "stored": stored,
            "draws": draws,
        }


def markdown(report: dict[str, Any]) -> str:
    """A table of stored rollouts and one of batch contents per run."""
    lines = [
        "# Replay contents and what the batches teach, per class of the goal",
        "",
        f"Command: `{report['command']}`  ",
        f"Commit: `{report['commit']}`, seed {report['seed']}, {report['batches']} batches per draw.",
        "",
        "ended / passed: stored rollouts whose last configuration is in the class / that are in it at some "
        "step after the first. goal share: share of a batch's transitions whose relabelled goal is in the "
        "class; positives: transitions per batch that reach such a goal at that step (not satisfied before "
        "it); from rollouts ending in it: share of the batch drawn from rollouts that ended in the class. "
        "uniform: plain replay's draw; stratified: rollouts drawn uniformly over the classes they ended in.",
    ]
    for run in report["runs"]:
        her = run["her"]
        lines += [
            "",
            f"## {Path(run['run_dir']).name}",
            "",
            f"Checkpoint epoch {run['checkpoint_epoch']}, {run['env_steps']} env steps; "
            f"{run['rollouts_stored']} rollouts stored; HER {her['strategy']}, relabel probability "
            f"{her['relabel_probability']:.2f} per block, reward {her['reward']}; batches of "
            f"{run['batch_size']}; the run itself draws "
            f"{'stratified' if run['run_draws_stratified'] else 'uniformly'}.",
            "",
            *table_header(["class"], ["ended", "passed"]),
        ]
        for label, counts in run["stored"].items():
            lines.append(f"| {label} | {counts['ended']} | {counts['passed']} |")
        lines += [
            "",
            *table_header(["draw", "goal class"], ["goal share", "positives", "from rollouts ending in it"]),
        ]
        for draw, contents in run["draws"].items():
            for label, numbers in contents.items():
                lines.append(
                    f"| {draw} | {label} | {numbers['goal_share']:.4f} "
                    f"| {numbers['positives_per_batch']:.2f} | {numbers['from_rollouts_ending_in_it']:.4f} |"
                )
    return "\n".join(lines) + "\n"


def run_batch_probe(
    script: str,
    doc: str,
    out: str,
    batches: int,
    probe_run: Callable[[Path, argparse.Namespace], dict[str, Any]],
    markdown: Callable[[dict[str, Any]], str],
    argv: list[str] | None,
) -> int:
    """The main of a probe that draws batches from each run's replay: the run directories, ``--batches``
    (``batches`` by default), ``--batch-size``, ``--seed`` and ``--out``; writes its JSON and Markdown."""
    parser = probe_parser(doc, out)
    parser.add_argument("--batches", type=int, default=batches, help="batches drawn per run and draw")
    parser.add_argument("--batch-size", type=int, default=0, help="transitions per batch (0: the run's)")
    args = parser.parse_args(argv)
    if args.batches < 1:
        parser.error(f"--batches must be at least 1, got {args.batches}")
    if args.batch_size < 0:
        parser.error(f"--batch-size must be 0 (the run's) or positive, got {args.batch_size}")
    torch.set_num_threads(1)
    runs = [probe_run(run_dir, args) for run_dir in args.run_dirs]
    write_report(script, argv, {"seed": args.seed, "batches": args.batches}, runs, args.out, markdown)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Probe every run given; write the JSON and the Markdown tables."""
    return run_batch_probe("probe_replay.py", __doc__, "replay_probe", 200, probe_run, markdown, argv)


if __name__ == "__main__":
    raise SystemExit(main())
