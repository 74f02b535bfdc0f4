"""How a policy reaches goals that put a block off the table: lifted, or tilted past ``on_table``'s threshold.

``python benchmarks/probe_off_table.py RUN_DIR [RUN_DIR ...] --rollouts 200 --out PREFIX``

The goals probed are the configurations with one block off the table, no block above another and at most
one close pair (for two blocks: one block in the air, near the other or not). The authors' ``on_table``
holds while a block's centre is at most 0.426 m high, 1 mm above a resting block's 0.425 m, so such a goal
is also reached by tilting a block on the table or leaning it on another (a 5 cm cube on an edge has its
centre 10 mm higher, on a corner 18 mm). Each run (copied first, as in ``probe_grasp.py``) pursues each
goal directly for one planner sub-goal's rollout from coplanar starts (the evaluation's), with the
deterministic and the stochastic policy and uniform random actions. Per rollout: whether the goal's
configuration is reached at the end and at some step, and at the steps where it is reached whether the
goal's off-table block is *lifted* (held between the fingers at least 2 cm above rest, the lifting
diagnostic's test), *raised* (2 cm up but not held) or *low* (less than 2 cm up: tilted or leaning).
Writes ``PREFIX.json`` and ``PREFIX.md``.
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hme.envs.fetch_scene import BLOCK_REST_Z
from hme.envs.vector import FetchManipulateVectorEnv
from hme.fetch.diagnostics import LIFT_HEIGHT, block_positions, held_blocks
from hme.semantics.layout import layout
from probe_grasp import (
    ActFn,
    horizon,
    loaded_copy,
    metrics_row,
    perceived_on_table_z,
    probe_parser,
    random_act,
    reseed_policy,
    rollout,
    run_identity,
    spread_goals,
    table_header,
    write_report,
)

POLICIES = ("deterministic", "stochastic", "random")


def off_table_goals(n_blocks: int) -> tuple[np.ndarray, np.ndarray]:
    """(G, D) configurations with one block off the table, nothing above, at most one close pair; (G,)
    the off-table block of each."""
    lay = layout(n_blocks)
    goals, blocks = [], []
    for block in range(n_blocks):
        for close in itertools.chain([None], range(lay.n_close)):
            goal = -np.ones(lay.dim, dtype=np.int8)
            goal[lay.dim - n_blocks :] = 1
            goal[lay.dim - n_blocks + block] = -1
            if close is not None:
                goal[close] = 1
            goals.append(goal)
            blocks.append(block)
    return np.stack(goals), np.array(blocks, dtype=np.int64)


def summarise(
    observations: np.ndarray, achieved: np.ndarray, goals: np.ndarray, blocks: np.ndarray, n_blocks: int
) -> dict[str, Any]:
    """Shares of rollouts (K, T+1, ...) reaching their goal, and how the off-table block was up."""
    k = observations.shape[0]
    rows = np.arange(k)
    reached = (achieved == goals[:, None, :]).all(axis=-1)  # (K, T+1)
    z = block_positions(observations, n_blocks)[rows, :, blocks, 2]  # (K, T+1)
    held = held_blocks(observations, n_blocks)[rows, :, blocks]
    up = z >= BLOCK_REST_Z + LIFT_HEIGHT
    lifted, raised, low = up & held, up & ~held, ~up
    return {
        "rollouts": int(k),
        "end_goal": float(reached[:, -1].mean()),
        "ever_goal": float(reached.any(axis=1).mean()),
        "end_goal_lifted": float((reached[:, -1] & lifted[:, -1]).mean()),
        "end_goal_raised": float((reached[:, -1] & raised[:, -1]).mean()),
        "end_goal_low": float((reached[:, -1] & low[:, -1]).mean()),
        "ever_goal_lifted": float((reached & lifted).any(axis=1).mean()),
        "ever_goal_low": float((reached & low).any(axis=1).mean()),
        "ever_lifted": float(lifted.any(axis=1).mean()),
        "median_end_rise": float(np.median(z[:, -1] - BLOCK_REST_Z)),
    }


def probe_run(
    run_dir: Path, args: argparse.Namespace, random_cache: dict[tuple[int, float], dict[str, Any]]
) -> dict[str, Any]:
    """Copy, load and probe one run."""
    with loaded_copy(run_dir) as (run, rows):
        trainer: Any = run.trainer
        n_blocks = int(trainer.settings.n_blocks)
        steps, steps_from = horizon(run)
        row = metrics_row(rows, run.epoch)
        members, owners = off_table_goals(n_blocks)
        picks, seeds = spread_goals(members.shape[0], args.rollouts, args.seed)
        goals, blocks = members[picks], owners[picks]
        on_table_z = perceived_on_table_z(run)
        env = FetchManipulateVectorEnv(args.rollouts, n_blocks=n_blocks, num_threads=1, on_table_z=on_table_z)
        acts: dict[str, ActFn] = {"deterministic": trainer.act_deterministic, "stochastic": trainer.act}
        results: dict[str, Any] = {}
        try:
            for policy in POLICIES:
                began = time.perf_counter()
                if policy == "random" and (n_blocks, on_table_z) in random_cache:
                    results[policy] = random_cache[(n_blocks, on_table_z)]
                    continue
                if policy == "stochastic":
                    reseed_policy(trainer.agent, args.seed)
                act = random_act(args.seed + 1) if policy == "random" else acts[policy]
                none = np.zeros(0, dtype=np.int64)
                observations, achieved, _ = rollout(env, act, goals, none, seeds, "coplanar", steps)
                results[policy] = summarise(observations, achieved, goals, blocks, n_blocks)
                if policy == "random":
                    random_cache[(n_blocks, on_table_z)] = results[policy]
                numbers = results[policy]
                print(
                    f"  {run_dir.name}: {policy}: goal {numbers['end_goal']:.2f} (lifted "
                    f"{numbers['end_goal_lifted']:.2f}, low {numbers['end_goal_low']:.2f}) "
                    f"({time.perf_counter() - began:.0f} s)",
                    flush=True,
                )
        finally:
            env.close()
    return {
        **run_identity(run_dir, run.epoch, row),
        "tilt_rate_coplanar": float(row["tilt_rate/coplanar"]) if row.get("tilt_rate/coplanar") else None,
        "n_blocks": n_blocks,
        "on_table_z": on_table_z,
        "steps": steps,
        "steps_from": steps_from,
        "goal_codes": sorted({int("".join("1" if v > 0 else "0" for v in g), 2) for g in members}),
        "results": results,
    }


COLUMNS: tuple[tuple[str, str], ...] = (
    ("end_goal", "end goal"),
    ("end_goal_lifted", "end goal, lifted"),
    ("end_goal_raised", "end goal, raised"),
    ("end_goal_low", "end goal, low"),
    ("ever_goal", "goal any"),
    ("ever_goal_lifted", "goal any, lifted"),
    ("ever_goal_low", "goal any, low"),
    ("ever_lifted", "lifted any"),
    ("median_end_rise", "med end rise (m)"),
)


def markdown(report: dict[str, Any]) -> str:
    """A table per run."""
    lines = [
        "# Off-table goals: reached by lifting or by tilting",
        "",
        f"Command: `{report['command']}`  ",
        f"Commit: `{report['commit']}`, seed {report['seed']}, {report['rollouts']} rollouts per policy "
        "from coplanar starts, goals split evenly over the probed configurations.",
        "",
        "end goal: the last configuration is the goal; lifted: the goal's off-table block held between the "
        "fingers at least 2 cm above rest at that step; raised: 2 cm up, not held; low: less than 2 cm up "
        "(tilted on the table or leaning on the other block, its centre past 0.426 m); any: at some step; "
        "lifted any: the block lifted at some step, goal reached or not; med end rise: median height of "
        "that block above rest at the last step.",
    ]
    for run in report["runs"]:
        lines += [
            "",
            f"## {Path(run['run_dir']).name}",
            "",
            f"Checkpoint epoch {run['checkpoint_epoch']}, {run['env_steps']} env steps "
            f"(`tilt_rate/coplanar` of that row: {run['tilt_rate_coplanar']}); {run['steps']} steps per "
            f"rollout ({run['steps_from']}); goal codes {run['goal_codes']}; the goal is reached as the "
            f"agent perceives it (`on_table` up to {run['on_table_z']} m).",
            "",
            *table_header(["policy"], [label for _, label in COLUMNS]),
        ]
        for policy, numbers in run["results"].items():
            cells = [f"{numbers[key]:.3f}" for key, _ in COLUMNS]
            lines.append(f"| {policy} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Probe every run given; write the JSON and the Markdown table."""
    parser = probe_parser(__doc__, "off_table_probe")
    parser.add_argument(
        "--rollouts", type=int, default=200, help="rollouts per policy (worlds stepped together)"
    )
    args = parser.parse_args(argv)
    if args.rollouts < 1:
        parser.error(f"--rollouts must be at least 1, got {args.rollouts}")
    torch.set_num_threads(1)
    random_cache: dict[tuple[int, float], dict[str, Any]] = {}
    runs = [probe_run(run_dir, args, random_cache) for run_dir in args.run_dirs]
    fields = {"seed": args.seed, "rollouts": args.rollouts}
    write_report("probe_off_table.py", argv, fields, runs, args.out, markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
