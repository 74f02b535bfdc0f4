"""How must the arm let go to leave a stack of three standing? Scripted releases from raised starts.

``python benchmarks/probe_release.py --worlds 96 --out PREFIX``

No policy: from stack_held starts whose stack of two stands right below the held block with a gap under it
(``trainer.starts.stack_held_under=1``, ``stack_held_under_gap``), every world first commands the fingers
open with the arm still for ``k`` steps (``--still``, default 0 1 2 3 5), then moves with the fingers open
for ``--steps`` steps (default 12) in one of these ways:

* ``still``: no motion (the scripted release of ``probe_building.py --released``);
* ``up``: full upward motion;
* ``side``: full horizontal motion in a direction drawn per world (seeded);
* ``up-side``: both at once, a vertical command of +0.8 and a horizontal one of norm 1.0 (about what a
  trained policy of the lifting study commands when it lets go: +0.82 and 0.99).

``--horizontal NORM [NORM ...]`` runs ``side`` and ``up-side`` once per horizontal norm (default 1.0),
named ``side@NORM`` and ``up-side@NORM`` where a norm other than 1 is asked for: how much sideways motion
a release tolerates.

With ``k = 0`` the motion starts at the step the fingers are first commanded open (a moving release). For
each schedule: the share of worlds in the stack of three after the ``k`` still steps, at the end, and at
any step, and the median distance the released block ends from its place on the stack. Three blocks; the
physics is the one the runs train in (one thread, the authors' ``on_table`` threshold). Writes
``PREFIX.json`` and ``PREFIX.md``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from hme.envs.vector import FetchManipulateVectorEnv
from hme.fetch.diagnostics import block_positions
from hme.semantics.layout import ON_TABLE_Z
from probe_building import STILL_OPEN, held_over_goals, roll
from probe_grasp import write_report

MOTIONS = ("still", "up", "side", "up-side")
"""The ways the arm moves after the still steps, fingers open (see the module docstring)."""
UP_SIDE = 0.8
"""The vertical command of ``up-side``."""


def motion_actions(
    motion: str, worlds: int, rng: np.random.Generator, horizontal_norm: float = 1.0
) -> np.ndarray:
    """(worlds, 4) the action of ``motion`` in each world: fingers open, a horizontal direction per world
    (of norm ``horizontal_norm`` for ``side`` and ``up-side``)."""
    angle = rng.uniform(0.0, 2.0 * np.pi, size=worlds)
    horizontal = horizontal_norm * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    action = np.broadcast_to(STILL_OPEN, (worlds, 4)).copy()
    if motion == "up":
        action[:, 2] = 1.0
    elif motion == "side":
        action[:, :2] = horizontal
    elif motion == "up-side":
        action[:, :2] = horizontal
        action[:, 2] = UP_SIDE
    elif motion != "still":
        raise ValueError(f"unknown motion {motion!r}; expected one of {', '.join(MOTIONS)}")
    return action.astype(np.float32)


def release_schedule(
    env: FetchManipulateVectorEnv,
    still: int,
    motion: str,
    steps: int,
    gap: float,
    seed: int,
    horizontal_norm: float = 1.0,
) -> dict[str, float]:
    """One schedule over every world of ``env``: ``still`` steps arm still and fingers open, then ``steps``
    of ``motion`` (sideways at ``horizontal_norm``); the shares in the stack of three (after the still
    steps, at the end, ever) and the released block's median distance from its place (m), over the worlds
    that got a raised start."""
    placed, goals, held, target = held_over_goals(env, "stack_held", seed, ON_TABLE_Z, True, gap)
    obs = env.set_goals(goals)
    hold = np.broadcast_to(STILL_OPEN, (env.num_envs, 4)).copy()
    move = motion_actions(motion, env.num_envs, np.random.default_rng(seed + 1), horizontal_norm)
    schedule = iter([hold] * still + [move] * steps)
    trajectory = roll(env, lambda *_: next(schedule), obs, still + steps)
    in_goal = (trajectory["configs"] == goals[:, None]).all(axis=2)  # (K, T+1)
    rows = np.arange(env.num_envs)
    final = block_positions(trajectory["observations"][:, -1], env.n_blocks)
    moved = np.linalg.norm(final[rows, held] - target, axis=1)
    return {
        "worlds": int(placed.sum()),
        "after_still": float(in_goal[placed, still].mean()),
        "end": float(in_goal[placed, -1].mean()),
        "ever": float(in_goal[placed].any(axis=1).mean()),
        "median_offset_m": float(np.median(moved[placed])),
    }


def markdown(report: dict[str, Any]) -> str:
    """The end shares as a table (motion x still steps), then every number."""
    still = report["still"]
    lines = [
        "# Scripted releases from raised starts",
        "",
        f"`{report['command']}` (commit {report['commit']}): {report['worlds']} worlds, gap "
        f"{report['gap']} m, {report['steps']} steps of the motion after the still steps, seed "
        f"{report['seed']}.",
        "",
        "Share of worlds in the stack of three at the end:",
        "",
        "| motion after letting go | " + " | ".join(f"{k} still steps" for k in still) + " |",
        "|---|" + "---:|" * len(still),
    ]
    for motion in report["schedules"]:
        cells = [f"{report['results'][f'{motion}/{k}']['end']:.3f}" for k in still]
        lines.append(f"| {motion} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "| schedule | worlds | in S3 after the still steps | at the end | ever | released block's median "
        "distance from its place (cm) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for key, r in report["results"].items():
        lines.append(
            f"| {key} | {r['worlds']} | {r['after_still']:.3f} | {r['end']:.3f} | {r['ever']:.3f} | "
            f"{100 * r['median_offset_m']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run every schedule; write the JSON and the Markdown."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--worlds", type=int, default=96, help="worlds per schedule")
    parser.add_argument("--still", type=int, nargs="+", default=[0, 1, 2, 3, 5], help="still steps to try")
    parser.add_argument("--steps", type=int, default=12, help="steps of the motion after the still steps")
    parser.add_argument("--motions", nargs="+", default=list(MOTIONS), choices=MOTIONS)
    parser.add_argument(
        "--horizontal", type=float, nargs="+", default=[1.0], help="horizontal norms of side and up-side"
    )
    parser.add_argument("--gap", type=float, default=0.02, help="trainer.starts.stack_held_under_gap (m)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("probe_out/release_probe"))
    args = parser.parse_args(argv)
    if args.worlds < 1:
        parser.error(f"--worlds must be at least 1, got {args.worlds}")
    if min(args.still) < 0 or args.steps < 0:
        parser.error(f"--still and --steps must be 0 or more, got {args.still} and {args.steps}")
    if min(args.horizontal) < 0.0 or max(args.horizontal) > 1.0:
        parser.error(f"--horizontal norms must lie in [0, 1] (the action's range), got {args.horizontal}")
    if args.gap <= 0.0:
        parser.error(f"--gap must be above 0 (a start not yet perceived as the stack), got {args.gap}")
    env = FetchManipulateVectorEnv(args.worlds, n_blocks=3, num_threads=1, on_table_z=ON_TABLE_Z)
    schedules = [
        (motion if norm == 1.0 or motion in ("still", "up") else f"{motion}@{norm:g}", motion, norm)
        for motion in args.motions
        for norm in (args.horizontal if motion in ("side", "up-side") else [1.0])
    ]
    results: dict[str, Any] = {}
    try:
        for name, motion, norm in schedules:
            for still in args.still:
                began = time.perf_counter()
                r = release_schedule(env, still, motion, args.steps, args.gap, args.seed, norm)
                results[f"{name}/{still}"] = r
                print(
                    f"{name}, {still} still steps: end {r['end']:.2f}, ever {r['ever']:.2f} "
                    f"({time.perf_counter() - began:.0f} s)",
                    flush=True,
                )
    finally:
        env.close()
    fields = {
        "worlds": args.worlds,
        "still": args.still,
        "steps": args.steps,
        "motions": args.motions,
        "horizontal": args.horizontal,
        "schedules": [name for name, _, _ in schedules],
        "gap": args.gap,
        "seed": args.seed,
        "results": results,
    }
    write_report("probe_release.py", argv, fields, None, args.out, markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
