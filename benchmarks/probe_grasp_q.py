"""Does the critic value closing the fingers on a block it should lift? Q over the gripper action at grasp.

``python benchmarks/probe_grasp_q.py RUN_DIR [RUN_DIR ...] --worlds 200 --out PREFIX``

Each run (copied first, as in ``probe_grasp.py``) is loaded from its latest checkpoint and put, in
``--worlds`` worlds, in the states where the next action decides a grasp: the open fingers around a block
resting on the table (``grasp``), the same 5 cm above it (``grasp@0.05``), and, for contrast, the block
already held in the closed fingers (``held``, where opening drops it). The goal is the stack with that
block on top. In each state the probe takes the policy's deterministic action, sets its gripper component
(the fingers' target: negative closes, positive opens) to each value of a grid from -1 to 1 and evaluates
min(Q1, Q2) of the twin critic there, the motion part unchanged; 16 uniform random actions give the
spread of Q the critic has over actions at all. Per start: mean Q at each gripper value, the share of
worlds whose best gripper value closes, the critic's close-minus-open gap, and what the actor itself
does with the gripper (its mean and the share of worlds where it closes). No physics is stepped after the
start for the Q values, and no training random number is drawn. Then the deterministic policy acts for
``--trace-steps`` steps from the same states: per step, the mean gripper and vertical components of its
actions, the fingers' summed opening, the shares of worlds whose fingers are at the block's width (within
3 mm), whose two fingers both touch the goal's upper block (MuJoCo's contacts), that hold it by the
lifting diagnostic's geometric test (``held_blocks``) and where that test agrees with the contacts, and
that have the block 2 cm or more above rest (raised, held or not), and its mean rise, to see what follows
the first close. Writes ``PREFIX.json`` and ``PREFIX.md``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import torch

from hme.envs.fetch_scene import BLOCK_HALF_SIZE, BLOCK_REST_Z
from hme.envs.vector import FetchManipulateVectorEnv
from hme.fetch.diagnostics import FINGER_TOLERANCE, LIFT_HEIGHT, block_positions, finger_contacts, held_blocks
from probe_grasp import (
    loaded_copy,
    metrics_row,
    perceived_on_table_z,
    probe_parser,
    rollout,
    run_identity,
    spread_goals,
    stack_goals,
    table_header,
    upper_blocks,
    write_report,
)

STARTS = ("grasp", "grasp@0.05", "held")
GRIPPER_GRID = np.linspace(-1.0, 1.0, 9)
RANDOM_ACTIONS = 16
EARLIER_GRIP_RADIUS = 0.02
"""The hold test up to commit ea362df: the block's centre within 2 cm of the grip site (fingers at width)."""
QUANTILES = (0.05, 0.5, 0.95)


@torch.no_grad()
def gripper_values(
    agent: Any, obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray, seed: int
) -> dict[str, Any]:
    """Q of the deterministic action with each gripper value of :data:`GRIPPER_GRID`, and the policy's own."""
    o, a, g = agent.inputs(obs, achieved, goal)
    mean, _ = agent.actor(o, a, g)
    policy = torch.tanh(mean)
    q = []
    for value in GRIPPER_GRID:
        action = policy.clone()
        action[:, 3] = float(value)
        q.append(torch.min(*agent.critic(o, a, g, action)))
    grid_q = torch.stack(q, dim=1).cpu().numpy()  # (K, len(grid))
    generator = torch.Generator(device=o.device).manual_seed(seed)
    n = o.shape[0]
    random = torch.rand((RANDOM_ACTIONS * n, policy.shape[1]), generator=generator, device=o.device) * 2 - 1
    repeat = [x.repeat(RANDOM_ACTIONS, 1) for x in (o, a, g)]
    random_q = torch.min(*agent.critic(*repeat, random)).reshape(RANDOM_ACTIONS, n).cpu().numpy()
    q_policy = torch.min(*agent.critic(o, a, g, policy)).cpu().numpy()
    closing = GRIPPER_GRID < 0
    gripper = policy[:, 3].cpu().numpy()
    return {
        "mean_q_by_gripper": [float(v) for v in grid_q.mean(axis=0)],
        "best_closes": float(closing[grid_q.argmax(axis=1)].mean()),
        "close_minus_open": float((grid_q[:, 0] - grid_q[:, -1]).mean()),
        "gripper_spread": float((grid_q.max(axis=1) - grid_q.min(axis=1)).mean()),
        "random_std": float(random_q.std(axis=0).mean()),
        "q_policy": float(q_policy.mean()),
        "policy_gripper_mean": float(gripper.mean()),
        "policy_closes": float((gripper < 0).mean()),
    }


def contacts_now(env: FetchManipulateVectorEnv, data: mujoco.MjData, upper: np.ndarray) -> np.ndarray:
    """(K,) whether both fingers touch each world's ``upper`` block now (MuJoCo's contacts)."""
    touching = np.zeros(env.num_envs, dtype=bool)
    for k in range(env.num_envs):
        env.batch.get_data(k, data)
        mujoco.mj_forward(env.model, data)
        touching[k] = finger_contacts(env.model, data, env.n_blocks)[upper[k]]
    return touching


def trace(
    env: FetchManipulateVectorEnv,
    act: Any,
    goals: np.ndarray,
    upper: np.ndarray,
    seeds: np.ndarray,
    start: str,
    steps: int,
) -> tuple[dict[str, Any], np.ndarray, np.ndarray, np.ndarray]:
    """Per step of a deterministic rollout, means over the worlds left in ``start``'s state (not crowded);
    also the (K, O) observations and (K, D) configurations of the start and the (K,) crowded mask."""
    actions: list[np.ndarray] = []
    touching: list[np.ndarray] = []
    data = mujoco.MjData(env.model)

    def recording(obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        touching.append(contacts_now(env, data, upper))
        action = np.asarray(act(obs, achieved, goal))
        actions.append(action)
        return action

    observations, achieved, crowded = rollout(env, recording, goals, upper, seeds, start, steps)
    touching.append(contacts_now(env, data, upper))
    placed = np.flatnonzero(~crowded)
    n_blocks = env.n_blocks
    worlds = observations[placed]
    rows = np.arange(placed.size)
    held = held_blocks(worlds, n_blocks)[rows, :, upper[placed]]  # (P, T+1)
    centre = block_positions(worlds, n_blocks)[rows, :, upper[placed]]  # (P, T+1, 3)
    offset = centre - worlds[..., :3]  # from the grip site
    rise = centre[..., 2] - BLOCK_REST_Z
    fingers = worlds[:, :, 3:5].sum(axis=-1)
    width = np.abs(fingers - 2.0 * BLOCK_HALF_SIZE) <= FINGER_TOLERANCE
    contact = np.stack(touching, axis=1)[placed]  # (P, T+1)
    taken = np.stack(actions, axis=1)[placed]  # (P, T, 4)
    radius_test = width & (np.linalg.norm(offset, axis=-1) <= EARLIER_GRIP_RADIUS)
    gripped = contact & (rise >= LIFT_HEIGHT)
    numbers = {
        "gripper_action": [float(v) for v in taken[..., 3].mean(axis=0)],
        "z_action": [float(v) for v in taken[..., 2].mean(axis=0)],
        "fingers": [float(v) for v in fingers.mean(axis=0)],
        "fingers_at_width": [float(v) for v in width.mean(axis=0)],
        "contacts": [float(v) for v in contact.mean(axis=0)],
        "held": [float(v) for v in held.mean(axis=0)],
        "held_agrees": [float(v) for v in (held == contact).mean(axis=0)],
        "raised": [float(v) for v in (rise >= LIFT_HEIGHT).mean(axis=0)],
        "rise": [float(v) for v in rise.mean(axis=0)],
        "held_within_2cm": [float(v) for v in radius_test.mean(axis=0)],
        "gripped_offset_quantiles": {
            axis: [float(q) for q in np.quantile(values[gripped], QUANTILES)] if gripped.any() else None
            for axis, values in (
                ("x", np.abs(offset[..., 0])),
                ("y", np.abs(offset[..., 1])),
                ("z", offset[..., 2]),
            )
        },
    }
    return numbers, observations[:, 0], achieved[:, 0], crowded


def probe_run(run_dir: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Copy, load and probe one run."""
    with loaded_copy(run_dir) as (run, rows):
        trainer: Any = run.trainer
        n_blocks = int(trainer.settings.n_blocks)
        row = metrics_row(rows, run.epoch)
        _, members = stack_goals(n_blocks)
        picks, seeds = spread_goals(members.shape[0], args.worlds, args.seed)
        goals = members[picks]
        upper = upper_blocks(goals, n_blocks)
        env = FetchManipulateVectorEnv(
            args.worlds, n_blocks=n_blocks, num_threads=1, on_table_z=perceived_on_table_z(run)
        )
        results: dict[str, Any] = {}
        try:
            for start in STARTS:
                began = time.perf_counter()
                traced, first, first_achieved, crowded = trace(
                    env, trainer.act_deterministic, goals, upper, seeds, start, args.trace_steps
                )
                placed = ~crowded
                numbers = gripper_values(
                    trainer.agent, first[placed], first_achieved[placed], goals[placed], args.seed
                )
                numbers["crowded"] = int(crowded.sum())
                numbers["trace"] = traced
                results[start] = numbers
                print(
                    f"  {run_dir.name}: {start}: best gripper value closes in {numbers['best_closes']:.2f}, "
                    f"close - open {numbers['close_minus_open']:+.3f}, policy closes in "
                    f"{numbers['policy_closes']:.2f} ({time.perf_counter() - began:.0f} s)",
                    flush=True,
                )
        finally:
            env.close()
    return {
        **run_identity(run_dir, run.epoch, row),
        "n_blocks": n_blocks,
        "results": results,
    }


def markdown(report: dict[str, Any]) -> str:
    """Two tables per run: the summary per start, and mean Q over the gripper grid."""
    grid = [f"{value:+.2f}" for value in GRIPPER_GRID]
    lines = [
        "# Q over the gripper action where a grasp is decided",
        "",
        f"Command: `{report['command']}`  ",
        f"Commit: `{report['commit']}`, seed {report['seed']}, {report['worlds']} worlds per start, goals "
        "the stacks with the grasped block on top, split evenly.",
        "",
        "Gripper value: the action's fingers component (negative closes, positive opens), the motion "
        "part being the policy's deterministic action. best closes: share of worlds whose highest-Q "
        "gripper value is negative; close - open: mean Q at -1 minus Q at +1; spread: mean over worlds "
        "of the highest minus the lowest Q on the grid; random std: mean over worlds of Q's std over 16 "
        "uniform random actions; policy closes: share of worlds where the deterministic action's gripper "
        "value is negative. Worlds where another block is in the way stay coplanar (crowded) and are "
        "left out.",
    ]
    for run in report["runs"]:
        lines += [
            "",
            f"## {Path(run['run_dir']).name}",
            "",
            f"Checkpoint epoch {run['checkpoint_epoch']}, {run['env_steps']} env steps.",
            "",
            *table_header(
                ["start"],
                [
                    "best closes",
                    "close - open",
                    "spread",
                    "random std",
                    "Q policy",
                    "policy gripper",
                    "policy closes",
                    "crowded",
                ],
            ),
        ]
        for start, n in run["results"].items():
            cells = [
                f"{n['best_closes']:.2f}",
                f"{n['close_minus_open']:+.3f}",
                f"{n['gripper_spread']:.3f}",
                f"{n['random_std']:.3f}",
                f"{n['q_policy']:.3f}",
                f"{n['policy_gripper_mean']:+.2f}",
                f"{n['policy_closes']:.2f}",
                str(n["crowded"]),
            ]
            lines.append(f"| {start} | " + " | ".join(cells) + " |")
        lines += ["", *table_header(["start"], [f"Q at {value}" for value in grid])]
        for start, n in run["results"].items():
            lines.append(f"| {start} | " + " | ".join(f"{q:.3f}" for q in n["mean_q_by_gripper"]) + " |")
        for start, n in run["results"].items():
            steps = len(n["trace"]["gripper_action"])
            lines += [
                "",
                f"Deterministic trace from `{start}` (means over the worlds; the state after step t):",
                "",
                *table_header(
                    ["t"],
                    [
                        "gripper action",
                        "z action",
                        "fingers (m)",
                        "at width",
                        "both fingers touch",
                        "held (test)",
                        "test agrees",
                        "held (earlier 2 cm test)",
                        "raised",
                        "rise (m)",
                    ],
                ),
            ]
            quantiles = n["trace"]["gripped_offset_quantiles"]
            if quantiles["x"] is not None:
                spans = "; ".join(
                    f"{label} " + " / ".join(f"{100 * q:+.2f}" for q in quantiles[axis])
                    for axis, label in (("x", "|dx|"), ("y", "|dy|"), ("z", "dz"))
                )
                lines += [
                    "",
                    "Block centre minus grip site (cm, 5 % / median / 95 %) over the steps where both "
                    f"fingers touch the block and it is 2 cm or more up: {spans}.",
                    "",
                ]
            for t in range(steps):
                lines.append(
                    f"| {t} | {n['trace']['gripper_action'][t]:+.2f} | {n['trace']['z_action'][t]:+.2f} "
                    f"| {n['trace']['fingers'][t + 1]:.4f} | {n['trace']['fingers_at_width'][t + 1]:.2f} "
                    f"| {n['trace']['contacts'][t + 1]:.2f} | {n['trace']['held'][t + 1]:.2f} "
                    f"| {n['trace']['held_agrees'][t + 1]:.2f} | {n['trace']['held_within_2cm'][t + 1]:.2f} "
                    f"| {n['trace']['raised'][t + 1]:.2f} | {n['trace']['rise'][t + 1]:+.4f} |"
                )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Probe every run given; write the JSON and the Markdown tables."""
    parser = probe_parser(__doc__, "grasp_q_probe")
    parser.add_argument("--worlds", type=int, default=200, help="worlds per start")
    parser.add_argument("--trace-steps", type=int, default=10, help="steps of the deterministic trace")
    args = parser.parse_args(argv)
    if args.worlds < 1:
        parser.error(f"--worlds must be at least 1, got {args.worlds}")
    if args.trace_steps < 1:
        parser.error(f"--trace-steps must be at least 1, got {args.trace_steps}")
    torch.set_num_threads(1)
    runs = [probe_run(run_dir, args) for run_dir in args.run_dirs]
    write_report(
        "probe_grasp_q.py", argv, {"seed": args.seed, "worlds": args.worlds}, runs, args.out, markdown
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
