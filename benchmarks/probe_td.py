"""Where a run's critic loss comes from: the TD errors of its training batches, per class of the goal.

``python benchmarks/probe_td.py RUN_DIR [RUN_DIR ...] --batches 50 --out PREFIX``

Each run (copied first, as in ``probe_grasp.py``) is loaded from its latest checkpoint, replay included,
and batches are drawn with the run's own hindsight sampler and draw (plain or stratified), without
training. For every transition, :meth:`hme.rl.sac.SACAgent.td_errors` gives the target of the next update
and the squared errors of both critics (``loss/critic`` is their batch mean). They are grouped by the class
of the relabelled goal and by what the step does to it: *reached* (satisfied after the step, not before),
*kept* (before and after), *lost* (before, not after) and *away* (neither). Per group: its rows and share
of the batch, the mean squared error, its share of the loss, the mean target and min(Q1, Q2), the share of
bootstrapped targets above :func:`hme.rl.sac.largest_return` (a return no reward sequence allows; taken
before ``sac.clip_target`` caps them, so on a clipped run it is the share the clip binds on), and the mean
reward.
Comparing a run's checkpoints before and after its critic broke down tells which transitions the error
grew on. Writes ``PREFIX.json`` and ``PREFIX.md``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from hme.goals.evaluation import class_names
from probe_grasp import loaded_copy, metrics_row, run_identity, table_header
from probe_replay import class_ids, run_batch_probe

STEPS = ("reached", "kept", "lost", "away")
"""What a transition's step does to its relabelled goal."""


def step_kinds(batch: Any) -> np.ndarray:
    """(B,) index into :data:`STEPS` of each transition."""
    before = (batch.achieved == batch.goal).all(axis=1)
    after = (batch.next_achieved == batch.goal).all(axis=1)
    return np.select([after & ~before, after & before, before & ~after], [0, 1, 2], default=3)


def grouped(keys: np.ndarray, columns: dict[str, np.ndarray], labels: tuple[str, ...]) -> dict[str, Any]:
    """Per label of ``keys`` (B,): the row count and the sum of each column."""
    n = len(labels)
    return {
        "rows": np.bincount(keys, minlength=n),
        **{name: np.bincount(keys, weights=value, minlength=n) for name, value in columns.items()},
    }


def summary(totals: dict[str, np.ndarray], labels: tuple[str, ...], loss_sum: float) -> dict[str, Any]:
    """Means per label from the summed columns; labels no row fell in are left out."""
    rows_all = float(totals["rows"].sum())
    out: dict[str, Any] = {}
    for i, label in enumerate(labels):
        rows = float(totals["rows"][i])
        if rows == 0:
            continue
        out[label] = {
            "rows": int(rows),
            "share": rows / rows_all,
            "squared_error": float(totals["squared_error"][i]) / rows,
            "loss_share": float(totals["squared_error"][i]) / loss_sum,
            "target": float(totals["target"][i]) / rows,
            "q": float(totals["q"][i]) / rows,
            "above_bound": float(totals["above_bound"][i]) / rows,
            "reward": float(totals["reward"][i]) / rows,
        }
    return out


def td_by_group(trainer: Any, batches: int, batch_size: int, seed: int) -> dict[str, Any]:
    """The TD errors of ``batches`` batches, grouped by the goal's class and by class and step."""
    names = class_names(int(trainer.settings.n_blocks))
    classes = (*names, "none")
    pairs = tuple(f"{label}/{step}" for label in classes for step in STEPS)
    bound = trainer.agent.largest_return(trainer.sampler.max_reward)
    rng = np.random.default_rng(seed)
    by_class: dict[str, np.ndarray] = {}
    by_pair: dict[str, np.ndarray] = {}
    for index in range(batches):
        batch = trainer.sampler.sample(trainer.replay, batch_size, rng)
        td = trainer.agent.td_errors(batch, seed=seed + index)
        columns = {
            "squared_error": td["squared_error"].astype(np.float64),
            "target": td["target"].astype(np.float64),
            "q": np.minimum(td["q1"], td["q2"]).astype(np.float64),
            "above_bound": (td["bootstrap"] > bound).astype(np.float64),
            "reward": batch.reward.astype(np.float64),
        }
        goal_class = class_ids(batch.goal, names)
        for totals, keys, labels in (
            (by_class, goal_class, classes),
            (by_pair, goal_class * len(STEPS) + step_kinds(batch), pairs),
        ):
            for name, value in grouped(keys, columns, labels).items():
                totals[name] = totals.get(name, 0) + value
    loss_sum = float(by_class["squared_error"].sum())
    return {
        "largest_return": bound,
        "loss": loss_sum / float(by_class["rows"].sum()),
        "by_class": summary(by_class, classes, loss_sum),
        "by_class_and_step": summary(by_pair, pairs, loss_sum),
    }


def probe_run(run_dir: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Copy, load and probe one run."""
    with loaded_copy(run_dir) as (run, rows):
        trainer: Any = run.trainer
        row = metrics_row(rows, run.epoch)
        batch_size = args.batch_size or int(trainer.agent.config.batch_size)
        began = time.perf_counter()
        result = td_by_group(trainer, args.batches, batch_size, args.seed)
        worst = max(result["by_class"].items(), key=lambda item: item[1]["loss_share"])
        print(
            f"  {run_dir.name}: loss {result['loss']:.2f} (the row's loss/critic "
            f"{row.get('loss/critic', '-')}); largest share: {worst[0]} {worst[1]['loss_share']:.2f} "
            f"({time.perf_counter() - began:.0f} s)",
            flush=True,
        )
        return {
            **run_identity(run_dir, run.epoch, row),
            "row_loss_critic": float(row["loss/critic"]) if row.get("loss/critic") else None,
            "batch_size": batch_size,
            "run_draws_stratified": trainer.sampler.rollouts is not None,
            "clip_target": bool(trainer.agent.config.clip_target),
            **result,
        }


def markdown(report: dict[str, Any]) -> str:
    """One table per run by goal class, one by class and step."""
    lines = [
        "# Where the critic loss comes from: TD errors per class of the goal",
        "",
        f"Command: `{report['command']}`  ",
        f"Commit: `{report['commit']}`, seed {report['seed']}, {report['batches']} batches per run.",
        "",
        "share: of the batch's transitions; squared error: (Q1 - y)^2 + (Q2 - y)^2 with y the next update's "
        "target (its batch mean is `loss/critic`); loss share: of the summed squared errors; target, min Q, "
        "reward: means; above bound: the share of targets above the largest return possible, before any clip "
        "(`sac.clip_target` caps these). Steps: "
        "reached (the goal holds after the step, not before), kept (before and after), lost (before, not "
        "after), away (neither).",
    ]
    for run in report["runs"]:
        row_loss = "-" if run["row_loss_critic"] is None else f"{run['row_loss_critic']:.2f}"
        lines += [
            "",
            f"## {Path(run['run_dir']).name}",
            "",
            f"Checkpoint epoch {run['checkpoint_epoch']}, {run['env_steps']} env steps; batches of "
            f"{run['batch_size']}, drawn {'stratified' if run['run_draws_stratified'] else 'uniformly'} as "
            f"the run does; the largest return possible {run['largest_return']:.1f}"
            f"{' (the run clips its targets there)' if run.get('clip_target') else ''}. Loss over the "
            f"batches {run['loss']:.2f} (the epoch's `loss/critic`: {row_loss}).",
            "",
        ]
        numbers = ["rows", "share", "squared error", "loss share", "target", "min Q", "above bound", "reward"]
        for key, title in (("by_class", "goal class"), ("by_class_and_step", "goal class / step")):
            lines += table_header([title], numbers)
            for label, group in run[key].items():
                lines.append(
                    f"| {label} | {group['rows']} | {group['share']:.4f} | {group['squared_error']:.2f} | "
                    f"{group['loss_share']:.3f} | {group['target']:.1f} | {group['q']:.1f} | "
                    f"{group['above_bound']:.4f} | {group['reward']:.3f} |"
                )
            lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    """Probe every run given; write the JSON and the Markdown tables."""
    return run_batch_probe("probe_td.py", __doc__, "td_probe", 50, probe_run, markdown, argv)


if __name__ == "__main__":
    raise SystemExit(main())
