"""Does a policy put the third block on? Direct rollouts towards stacks of three and pyramids.

``python benchmarks/probe_building.py RUN_DIR [RUN_DIR ...] --rollouts 96 --out PREFIX``

Each run is copied and loaded as :mod:`probe_grasp` does (the runs may be training). Its policy then pursues
one goal per rollout directly, without the planner, for the run's evaluation horizon, from

* **stack_held** starts (``trainer.starts.stack_held``: a stack of two, the third block in the closed
  gripper), towards the stack of three with the held block on top; with ``--under``, their stack stands
  right below the held block (``trainer.starts.stack_held_under``: one opening from the stack of three),
  and with ``--under-gap GAP`` the held block's bottom is ``GAP`` m above the stack's top
  (``trainer.starts.stack_held_under_gap``: not yet the stack of three);
* **pair_held** starts (``trainer.starts.pair_held``: two blocks side by side, the third one held), towards
  the pyramid with the held block on both;
* with ``--stack``, **stack** starts too (``trainer.starts.stack`` with stacks of two: the third block on
  the table), towards the stack of three with the free block on top (a grasp, a lift, a carry and a
  release away: ``trainer.starts.stack_build_goals``; no coplanar rows of their own);
* **coplanar** starts (the evaluation's), towards the same goals.

A goal is the configuration of the start's blocks with the held block put on the stack (on the pair), so
from its start it is one carry and a release away. Worlds whose start fell back to a held one (no room for
the stack or the pair) are left out and counted. With the deterministic policy (tanh of the mean, as
evaluation) and the stochastic one (as training). With ``--trace``, the rollouts from the held-over starts
are also followed step by step: the share of worlds whose gripper command opens (> 0), the share still
holding the block, and the held block's median offset from where the goal puts it (height and horizontal
distance). With ``--released STEPS`` (and ``--under``), the stack_held starts are first released by the
script: ``STEPS`` steps with the arm still and the fingers commanded open, so that the held block drops
onto the stack and the open gripper stands around it (the state a learnt release leads to); the policy
then takes over towards the same goal, and "end goal" says whether it leaves the stack of three standing.
Where the policy takes over from a stack_held start (released or not), the twin critic's min(Q1, Q2) is
read for the policy's deterministic action, for staying still (no motion, fingers open), for rising (full
upward motion, fingers open) and for 16 uniform random actions (no physics stepped, no training random
number drawn). With ``--paths DRAWS``, the training planner is asked for DRAWS paths per world from each
start's configuration to its goal (the run's semantic graph and planner settings): training pursues such a
goal along them, so where a path has stepping stones the goal's rollout does not start from the start
itself, as the probe's direct rollouts do. Writes ``PREFIX.json`` and ``PREFIX.md``. Three blocks.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Hashable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hme.agent.semantic_graph import SemanticGraph
from hme.envs.vector import FetchManipulateVectorEnv
from hme.fetch.diagnostics import block_positions, held_blocks
from hme.fetch.episodes import PlannerSettings, plan_paths
from hme.fetch.starts import (
    PAIR_HELD,
    STACK,
    STACK_HELD,
    StartSampler,
    StartsConfig,
    build_blocks,
    build_positions,
)
from hme.goals.evaluation import CLASS_NAMES, classify_codes
from hme.semantics.configuration import pack_configurations
from hme.semantics.layout import configurations_from_positions
from probe_grasp import (
    horizon,
    loaded_copy,
    metrics_row,
    perceived_on_table_z,
    probe_parser,
    reseed_policy,
    run_identity,
    table_header,
    write_report,
)

BUILDS = {"stack_held": ("S3", STACK_HELD), "pair_held": ("P3", PAIR_HELD), "stack": ("S3", STACK)}
"""Each start type probed: the class one build (a release from a held-over start; a grasp, a carry and a
release from a stack start) makes from it, and its id."""
POLICIES = ("deterministic", "stochastic")
TRACE_STEPS = (0, 1, 2, 3, 5, 8, 12, 20)
"""Steps shown by ``--trace`` (and the last one)."""
STARTS = ("stack_held", "pair_held", "coplanar")
STILL_OPEN = np.array([0.0, 0.0, 0.0, 1.0], dtype=np.float32)
"""The scripted release's action: no motion, the fingers commanded open."""
RISE_OPEN = np.array([0.0, 0.0, 1.0, 1.0], dtype=np.float32)
"""Full upward motion with the fingers open: moving away from a built stack without touching it."""
RANDOM_ACTIONS = 16


def held_over_goals(
    env: FetchManipulateVectorEnv,
    start: str,
    seed: int,
    on_table_z: float,
    under: bool = False,
    under_gap: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Reset ``env`` and arrange ``start`` starts (stack_held ones right over their stack with ``under``,
    ``under_gap`` m above it if given; stack ones two high); returns (K,) whether each world got one (not a
    held fallback), (K, D) its goal (its blocks with the held one, or the free one, put on top), (K,) that
    block and (K, 3) where the goal puts its centre."""
    k, n_blocks = env.num_envs, env.n_blocks
    env.reset(seed=seed)
    over = under and start == "stack_held"
    config = StartsConfig(
        **{start: 1.0},
        stack_held_under=1.0 if over else 0.0,
        stack_held_under_gap=under_gap if over else None,
        stack_of_two=1.0,
    )
    sampler = StartSampler(config, n_blocks, np.random.default_rng(seed))
    draw, obs = sampler.start(env, np.arange(k))
    placed = draw.kinds == BUILDS[start][1]
    target = build_positions(draw, obs["observation"], n_blocks)
    goals = configurations_from_positions(target, on_table_z)
    moved = np.where(
        draw.held_blocks >= 0, draw.held_blocks, build_blocks(draw, obs["observation"], n_blocks)
    )
    return placed, goals, moved, target[np.arange(k), moved]


def planned_lengths(
    graph: SemanticGraph[Hashable],
    settings: PlannerSettings,
    start_configs: np.ndarray,
    goals: np.ndarray,
    draws: int,
    seed: int,
) -> dict[int, float]:
    """Shares of the training planner's paths (``draws`` per world, with ``graph`` and ``settings``) from
    each start configuration to its goal, by number of sub-goals: 1 is the goal itself, more go through
    stepping stones first, so that the goal's rollout starts where the last of them left the world."""
    starts = pack_configurations(start_configs, check=False).tolist()
    targets = pack_configurations(goals, check=False).tolist()
    rng = np.random.default_rng(seed)
    lengths = np.array(
        [len(path) for _ in range(draws) for path in plan_paths(starts, targets, graph, settings, rng)]
    )
    return {int(n): float((lengths == n).mean()) for n in np.unique(lengths)}


def roll(env: FetchManipulateVectorEnv, act: Any, obs: dict[str, np.ndarray], steps: int) -> dict[str, Any]:
    """``steps`` steps of ``act`` from ``obs`` (0 or more); returns (K, T+1, D) configurations, (K, T+1, O)
    observations and (K, T, 4) actions."""
    configs, observations, actions = [obs["achieved_goal"]], [obs["observation"]], []
    for _ in range(steps):
        actions.append(act(obs["observation"], obs["achieved_goal"], obs["desired_goal"]))
        obs, *_ = env.step(actions[-1])
        configs.append(obs["achieved_goal"])
        observations.append(obs["observation"])
    return {
        "configs": np.stack(configs, axis=1),
        "observations": np.stack(observations, axis=1),
        "actions": np.stack(actions, axis=1) if actions else np.zeros((env.num_envs, 0, 4), np.float32),
    }


def release(env: FetchManipulateVectorEnv, obs: dict[str, np.ndarray], steps: int) -> dict[str, np.ndarray]:
    """``steps`` scripted steps of :data:`STILL_OPEN` in every world; returns the observation after them."""
    action = np.broadcast_to(STILL_OPEN, (env.num_envs, STILL_OPEN.size)).copy()
    for _ in range(steps):
        obs, *_ = env.step(action)
    return obs


@torch.no_grad()
def handover_q(agent: Any, obs: dict[str, np.ndarray], seed: int) -> dict[str, float]:
    """Mean min(Q1, Q2) at ``obs`` of the policy's deterministic action, of :data:`STILL_OPEN`, of
    :data:`RISE_OPEN` and of :data:`RANDOM_ACTIONS` uniform actions; the shares of worlds where staying
    still and where rising are valued above the policy's action."""
    o, a, g = agent.inputs(obs["observation"], obs["achieved_goal"], obs["desired_goal"])
    mean, _ = agent.actor(o, a, g)
    policy = torch.tanh(mean)
    n = o.shape[0]

    def q_of(action: torch.Tensor) -> np.ndarray:
        return torch.min(*agent.critic(o, a, g, action)).reshape(-1).cpu().numpy()

    q_policy = q_of(policy)
    q_still = q_of(torch.as_tensor(STILL_OPEN, device=o.device).expand(n, -1))
    q_rise = q_of(torch.as_tensor(RISE_OPEN, device=o.device).expand(n, -1))
    generator = torch.Generator(device=o.device).manual_seed(seed)
    random = torch.rand((RANDOM_ACTIONS * n, policy.shape[1]), generator=generator, device=o.device) * 2 - 1
    repeat = [x.repeat(RANDOM_ACTIONS, 1) for x in (o, a, g)]
    q_random = torch.min(*agent.critic(*repeat, random)).reshape(RANDOM_ACTIONS, n).cpu().numpy()
    return {
        "q_policy": float(q_policy.mean()),
        "q_still": float(q_still.mean()),
        "q_rise": float(q_rise.mean()),
        "q_random_mean": float(q_random.mean()),
        "q_random_std": float(q_random.std(axis=0).mean()),
        "still_above_policy": float((q_still > q_policy).mean()),
        "rise_above_policy": float((q_rise > q_policy).mean()),
        "policy_z_mean": float(policy[:, 2].mean()),
        "policy_xy_norm": float(torch.linalg.vector_norm(policy[:, :2], dim=1).mean()),
    }


def trace(
    trajectory: dict[str, Any], held: np.ndarray, target: np.ndarray, n_blocks: int
) -> list[dict[str, float]]:
    """Per shown step t (:data:`TRACE_STEPS` and the last): the share of worlds whose gripper command at t
    opens, the share holding their block before it, and the held block's median height above and
    horizontal distance from ``target`` (cm) before it."""
    observations, actions = trajectory["observations"], trajectory["actions"]
    rows = np.arange(observations.shape[0])
    out = []
    for t in sorted({*(t for t in TRACE_STEPS if t < actions.shape[1]), actions.shape[1] - 1}):
        block = block_positions(observations[:, t], n_blocks)[rows, held]
        out.append(
            {
                "step": t,
                "opening": float((actions[:, t, 3] > 0).mean()),
                "held": float(held_blocks(observations[:, t], n_blocks)[rows, held].mean()),
                "height_cm": float(np.median(block[:, 2] - target[:, 2]) * 100),
                "distance_cm": float(np.median(np.linalg.norm(block[:, :2] - target[:, :2], axis=1)) * 100),
            }
        )
    return out


def summarise(
    trajectory: dict[str, Any], goals: np.ndarray, held: np.ndarray, class_name: str, n_blocks: int
) -> dict[str, Any]:
    """Shares of the rollouts that end in their goal, pass through it, end in its class and still hold,
    at the last step, the block they started with (``held``; -1: none)."""
    configs, observations = trajectory["configs"], trajectory["observations"]
    in_goal = (configs == goals[:, None]).all(axis=-1)
    classes = classify_codes(pack_configurations(configs[:, -1], check=False), n_blocks)
    rows = np.arange(configs.shape[0])
    holding = held_blocks(observations[:, -1], n_blocks)[rows, np.maximum(held, 0)] & (held >= 0)
    return {
        "rollouts": int(configs.shape[0]),
        "end_goal": float(in_goal[:, -1].mean()),
        "ever_goal": float(in_goal[:, 1:].any(axis=1).mean()),
        "end_class": float((classes == CLASS_NAMES.index(class_name)).mean()),
        "still_held": float(holding.mean()),
    }


def probe_run(run_dir: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Copy, load and probe one run."""
    with loaded_copy(run_dir) as (run, rows):
        trainer: Any = run.trainer
        n_blocks = int(trainer.settings.n_blocks)
        if n_blocks != 3:
            raise SystemExit(f"{run_dir}: the probe needs a 3-block run, got n_blocks={n_blocks}")
        steps, steps_from = horizon(run)
        on_table_z = perceived_on_table_z(run)
        row = metrics_row(rows, run.epoch)
        info: dict[str, Any] = {
            **run_identity(run_dir, run.epoch, row),
            "steps": steps,
            "steps_from": steps_from,
        }
        acts = {"deterministic": trainer.act_deterministic, "stochastic": trainer.act}
        env = FetchManipulateVectorEnv(args.rollouts, n_blocks=3, num_threads=1, on_table_z=on_table_z)
        results: dict[str, Any] = {}
        paths: dict[str, dict[int, float]] = {}
        probed = {start: build for start, build in BUILDS.items() if start != "stack" or args.stack}
        try:
            for start, (class_name, _) in probed.items() if args.paths else ():
                placed, goals, _, _ = held_over_goals(
                    env, start, args.seed, on_table_z, args.under, args.under_gap
                )
                start_configs = env.set_goals(goals)["achieved_goal"]
                paths[f"{start}->{class_name}"] = planned_lengths(
                    trainer.graph,
                    trainer.runner.settings,
                    start_configs[placed],
                    goals[placed],
                    args.paths,
                    args.seed,
                )
            for policy in POLICIES:
                for start, (class_name, _) in probed.items():
                    # coplanar starts towards a stack start's goals: the stack_held rows' coplanar->S3
                    for from_start in (start,) if start == "stack" else (start, "coplanar"):
                        began = time.perf_counter()
                        placed, goals, held, target = held_over_goals(
                            env, start, args.seed, on_table_z, args.under, args.under_gap
                        )
                        if from_start == "coplanar":
                            obs, _ = env.reset(seed=args.seed + 1, options={"goals": goals})
                            held = np.full_like(held, -1)
                        else:
                            obs = env.set_goals(goals)
                        released = args.released is not None and from_start == "stack_held"
                        if released:
                            obs = release(env, obs, args.released)
                        if from_start == "stack_held":
                            built = (obs["achieved_goal"] == goals).all(axis=1)
                            placed_obs = {name: value[placed] for name, value in obs.items()}
                            handover = {
                                "built": float(built[placed].mean()),
                                **handover_q(trainer.agent, placed_obs, args.seed),
                            }
                        reseed_policy(trainer.agent, args.seed)
                        trajectory = roll(env, acts[policy], obs, steps)
                        keep = {name: value[placed] for name, value in trajectory.items()}
                        numbers = summarise(keep, goals[placed], held[placed], class_name, 3)
                        numbers["fallbacks"] = int((~placed).sum())
                        if from_start == "stack_held":
                            numbers["handover"] = handover
                        if args.trace and from_start != "coplanar":
                            numbers["trace"] = trace(keep, held[placed], target[placed], 3)
                        start_name = f"{from_start} released" if released else from_start
                        key = f"{policy}/{start_name}->{class_name}"
                        results[key] = numbers
                        print(
                            f"  {run_dir.name}: {key}: end goal {numbers['end_goal']:.2f}, ever "
                            f"{numbers['ever_goal']:.2f}, end {class_name} {numbers['end_class']:.2f} "
                            f"({time.perf_counter() - began:.0f} s)",
                            flush=True,
                        )
        finally:
            env.close()
    return {**info, "results": results, **({"paths": paths} if paths else {})}


def markdown(report: dict[str, Any]) -> str:
    """One table per run."""
    lines = [
        "# Building probe: the third block put on a stack of two or a pyramid's base",
        "",
        f"Command: `{report['command']}`  ",
        f"Commit: `{report['commit']}`, seed {report['seed']}, {report['rollouts']} worlds per cell (less "
        "the fallbacks: starts with no room for the stack or the pair, left out).",
        "",
        "Goal = the start's blocks with the held one put on the stack (on the pair): one carry and a release "
        "away from a stack_held (pair_held) start; coplanar rows pursue the same goals from the evaluation's "
        "starts. end goal: last configuration = goal; ever: at some step after the start; end class: the "
        "last configuration is in the class; still held: the start's held block in the grip at the end."
        + (
            " stack_held starts here have their stack right below the held block (--under)"
            + (
                f", the held block's bottom {report['under_gap']} m above the stack's top (--under-gap)."
                if report.get("under_gap") is not None
                else "."
            )
            if report["under"]
            else ""
        )
        + (
            " stack rows (--stack): a stack of two and the third block on the table, its goal that block put "
            "on the stack (a grasp, a lift, a carry and a release away)."
            if report.get("stack")
            else ""
        )
        + (
            f" Released rows: the stack_held starts after {report['released']} scripted steps with the arm "
            "still and the fingers open (--released); the policy takes over from there."
            if report.get("released") is not None
            else ""
        ),
        "",
    ]
    for run in report["runs"]:
        lines += [
            f"## {Path(run['run_dir']).name}",
            "",
            f"Checkpoint epoch {run['checkpoint_epoch']} ({run['env_steps']} env steps), {run['steps']} "
            f"steps per rollout ({run['steps_from']}).",
            "",
            *table_header(
                ["policy", "start -> goal"],
                ["rollouts", "fallbacks", "end goal", "ever goal", "end class", "still held"],
            ),
        ]
        for key, n in run["results"].items():
            policy, cell = key.split("/", 1)
            lines.append(
                f"| {policy} | {cell} | {n['rollouts']} | {n['fallbacks']} | {n['end_goal']:.3f} | "
                f"{n['ever_goal']:.3f} | {n['end_class']:.3f} | {n['still_held']:.3f} |"
            )
        lines.append("")
        handovers = {key: n["handover"] for key, n in run["results"].items() if "handover" in n}
        if handovers:
            lines += [
                "Where the policy takes over from a stack_held start (after the scripted release in "
                "released rows): built, the share of worlds in the goal (the stack of three) there; "
                "min(Q1, Q2) of the policy's deterministic action, of staying still with the fingers open, "
                "of rising with them open, and of 16 uniform random actions (mean, and its std over the "
                "actions); the shares of worlds where staying still and rising are valued above the "
                "policy's action; the policy's mean vertical command and horizontal command's norm.",
                "",
                *table_header(
                    ["policy", "start -> goal"],
                    [
                        "built",
                        "Q policy",
                        "Q still",
                        "Q rise",
                        "Q random (std)",
                        "still > policy",
                        "rise > policy",
                        "policy z",
                        "policy |xy|",
                    ],
                ),
            ]
            for key, h in handovers.items():
                policy, cell = key.split("/", 1)
                lines.append(
                    f"| {policy} | {cell} | {h['built']:.2f} | {h['q_policy']:.3f} | {h['q_still']:.3f} | "
                    f"{h['q_rise']:.3f} | {h['q_random_mean']:.3f} ({h['q_random_std']:.3f}) | "
                    f"{h['still_above_policy']:.2f} | {h['rise_above_policy']:.2f} | "
                    f"{h['policy_z_mean']:+.2f} | {h['policy_xy_norm']:.2f} |"
                )
            lines.append("")
        if run.get("paths"):
            longest = max(max(shares) for shares in run["paths"].values())
            lines += [
                f"Planned paths ({report['paths']} draws of the training planner per world, with the run's "
                "semantic graph and planner settings): the share of paths from each start's configuration to "
                "its goal by number of sub-goals; 1 is the goal itself, more go through stepping stones "
                "first, so the goal's rollout starts where they left the world (the probe's rollouts above "
                "are direct).",
                "",
                *table_header(
                    ["start -> goal"], [f"{n} sub-goal{'s' if n > 1 else ''}" for n in range(1, longest + 1)]
                ),
                *(
                    f"| {cell} | "
                    + " | ".join(f"{shares.get(n, 0.0):.3f}" for n in range(1, longest + 1))
                    + " |"
                    for cell, shares in run["paths"].items()
                ),
                "",
            ]
        for key, n in run["results"].items():
            if "trace" not in n:
                continue
            lines += [
                f"Trace, {key}: at each step, the share of worlds whose gripper command opens, the share "
                "holding the block, the block's median height above and distance from where the goal "
                "puts it (cm; the held block, or a stack start's free block).",
                "",
                *table_header(["step"], ["opening", "held", "height", "distance"]),
                *(
                    f"| {r['step']} | {r['opening']:.2f} | {r['held']:.2f} | {r['height_cm']:.1f} | "
                    f"{r['distance_cm']:.1f} |"
                    for r in n["trace"]
                ),
                "",
            ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Probe every 3-block run given; write the JSON and the Markdown tables."""
    parser = probe_parser(__doc__, "building_probe")
    parser.add_argument("--rollouts", type=int, default=96, help="worlds per start type and policy")
    parser.add_argument(
        "--under", action="store_true", help="stack_held starts with the stack right below the held block"
    )
    parser.add_argument(
        "--under-gap",
        type=float,
        default=None,
        help="with --under: the gap (m) between the held block's bottom and the stack's top "
        "(trainer.starts.stack_held_under_gap; default: as the initial pose leaves it)",
    )
    parser.add_argument(
        "--released",
        type=int,
        default=None,
        metavar="STEPS",
        help="with --under: release the stack_held starts' block by STEPS scripted steps (arm still, fingers "
        "open) before the policy takes over",
    )
    parser.add_argument(
        "--stack", action="store_true", help="probe stack starts too (a stack of two, the third block free)"
    )
    parser.add_argument(
        "--trace", action="store_true", help="follow the rollouts from held-over starts step by step"
    )
    parser.add_argument(
        "--paths",
        type=int,
        default=0,
        metavar="DRAWS",
        help="also plan DRAWS training paths per world from each start to its goal with the run's graph, "
        "and give their lengths (default: 0, none)",
    )
    args = parser.parse_args(argv)
    if args.rollouts < 1:
        parser.error(f"--rollouts must be at least 1, got {args.rollouts}")
    if args.paths < 0:
        parser.error(f"--paths must be 0 (none) or more, got {args.paths}")
    if args.under_gap is not None and not args.under:
        parser.error(f"--under-gap {args.under_gap} needs --under (it sets the gap of those starts)")
    if args.released is not None and (args.released < 1 or not args.under):
        parser.error(f"--released {args.released} needs --under and at least 1 step")
    torch.set_num_threads(1)
    runs = [probe_run(run_dir, args) for run_dir in args.run_dirs]
    fields = {
        "seed": args.seed,
        "rollouts": args.rollouts,
        "under": args.under,
        "under_gap": args.under_gap,
        "released": args.released,
        "stack": args.stack,
        "paths": args.paths,
    }
    write_report("probe_building.py", argv, fields, runs, args.out, markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
