"""Where the approach -> grasp -> lift chain breaks: direct policy rollouts towards S2 goals from checkpoints.

``python benchmarks/probe_grasp.py RUN_DIR [RUN_DIR ...] --rollouts 200 --out PREFIX``

Each run's ``config.json``, ``checkpoints/latest.pt`` and ``metrics.csv`` are copied into a temporary
directory first (the runs may be training and rewriting them) and the run is loaded from the copy with
:func:`hme.api.load_run`. Its policy then pursues each stacking goal (S2 for two blocks: the class of its
block count with one stack of two) directly, without the planner, for ``rollout_length`` steps (what one
rollout towards one (sub-)goal lasts in the run's planner evaluation; ``eval_direct_steps`` for a run that
evaluates directly), from

* **coplanar** starts (the evaluation's: blocks resting apart on the table), and
* **held** starts (the trainer's: the same reset, then the goal's upper block put in the closed gripper by
  :meth:`FetchManipulateVectorEnv.arrange_starts`), and
* **below** starts (the trainer's ``trainer.starts.below``: the upper block put on the table right below
  the gripper; a world where another block lies there stays coplanar, counted in ``crowded``), and
* **grasp** starts (``trainer.starts.grasp``: the gripper lowered to the table, fingers open, around the
  upper block; a world with another block in the open fingers' footprint stays coplanar, ``crowded``),
  and with ``--grasp-heights`` also the grip site that high above it (``trainer.starts.grasp_heights``),
  reported as ``grasp@<height>``,

with the deterministic policy (tanh of the mean, as evaluation), the stochastic one (as training) and
uniformly random actions (a reference that needs no run; computed once per block count and horizon).

Per rollout the block that must end on top (the upper block of the goal's ``above`` predicate) is
followed: grip-site distance, summed finger opening, held (:func:`hme.fetch.diagnostics.held_blocks`)
and height above rest. Writes ``PREFIX.json`` (all numbers) and ``PREFIX.md`` (a table per run).
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hme.api import LoadedRun, load_run
from hme.envs.fetch_scene import BLOCK_HALF_SIZE, BLOCK_REST_Z
from hme.envs.vector import FetchManipulateVectorEnv
from hme.fetch.diagnostics import LIFT_HEIGHT, block_positions, held_blocks
from hme.goals.evaluation import evaluation_classes
from hme.semantics.layout import ON_TABLE_Z, layout

ActFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

NEAR = 0.03
"""Grip-site distance (m) to the upper block that counts as an approach."""
OPEN_WIDTH = 2.0 * BLOCK_HALF_SIZE + 0.005
"""Summed finger opening (m) wider than a block, with a margin."""
KEEP_STEPS = (10, 25)
"""Steps after which held starts report the share still holding (and at the last step)."""
POLICIES = ("deterministic", "stochastic", "random")
START_TYPES = ("coplanar", "held", "below", "grasp")


def start_names(starts: list[str], grasp_heights: list[float]) -> list[str]:
    """The probed start cells: each start type, ``grasp`` once per height (``grasp@<h>`` above 0)."""
    names: list[str] = []
    for start in starts:
        if start != "grasp":
            names.append(start)
            continue
        names += ["grasp" if height == 0.0 else f"grasp@{height:g}" for height in grasp_heights]
    return names


def parse_start(name: str) -> tuple[str, float]:
    """``grasp@0.05`` -> (``grasp``, 0.05); any other name -> (name, 0.0)."""
    kind, _, height = name.partition("@")
    return kind, float(height) if height else 0.0


def stack_goals(n_blocks: int) -> tuple[str, np.ndarray]:
    """The class name of the stacks of two and its configurations (S2)."""
    return "S2", evaluation_classes(n_blocks)["S2"]


def upper_blocks(goals: np.ndarray, n_blocks: int) -> np.ndarray:
    """(G,) the block that is above another in each S2 goal (its single true ``above`` predicate)."""
    lay = layout(n_blocks)
    above = goals[:, lay.above_slice] > 0
    if not (above.sum(axis=1) == 1).all():
        raise ValueError("every goal must have exactly one above predicate (class S2)")
    result: np.ndarray = lay.above_pair_array[above.argmax(axis=1), 0]
    return result


def copy_run(run_dir: Path, into: Path) -> dict[str, Any]:
    """Copy config.json, checkpoints/latest.pt and metrics.csv of ``run_dir`` into ``into``; returns the
    last metrics row (as strings)."""
    (into / "checkpoints").mkdir(parents=True)
    shutil.copy2(run_dir / "config.json", into / "config.json")
    shutil.copy2(run_dir / "checkpoints" / "latest.pt", into / "checkpoints" / "latest.pt")
    rows: list[dict[str, str]] = []
    if (run_dir / "metrics.csv").is_file():
        shutil.copy2(run_dir / "metrics.csv", into / "probe_metrics.csv")
        with open(into / "probe_metrics.csv", newline="") as handle:
            rows = list(csv.DictReader(handle))
    return {"rows": rows}


@contextmanager
def loaded_copy(run_dir: Path) -> Iterator[tuple[LoadedRun, list[dict[str, str]]]]:
    """The run loaded from a temporary copy of ``run_dir`` (:func:`copy_run`), and its metrics rows."""
    with tempfile.TemporaryDirectory(prefix="probe_") as tmp:
        snapshot = copy_run(run_dir, Path(tmp) / "run")
        with load_run(Path(tmp) / "run") as run:
            yield run, snapshot["rows"]


def spread_goals(count: int, rollouts: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """For ``rollouts`` rollouts: indices into ``count`` goals, split evenly and shuffled, and one reset
    seed each (the same for every policy probed)."""
    rng = np.random.default_rng(seed)
    picks = rng.permutation(np.resize(np.arange(count), rollouts))
    seeds = rng.integers(0, 2**31 - 1, size=rollouts)
    return picks, seeds


def reseed_policy(agent: Any, seed: int) -> None:
    """Seed the stochastic policy's noise (the agent's generator, else torch's global one) for a probe."""
    generator = getattr(agent, "generator", None)
    if generator is not None:
        generator.manual_seed(seed)
    torch.manual_seed(seed)


def metrics_row(rows: list[dict[str, str]], epoch: int) -> dict[str, str]:
    """The metrics row of ``epoch`` (else the last row; empty without rows)."""
    for row in reversed(rows):
        if row.get("epoch") == str(epoch):
            return row
    return rows[-1] if rows else {}


def rollout(
    env: FetchManipulateVectorEnv,
    act: ActFn,
    goals: np.ndarray,
    upper: np.ndarray,
    seeds: np.ndarray,
    start: str,
    steps: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One batched rollout of ``env.num_envs`` worlds from ``start`` starts; returns (K, T+1, O)
    observations, (K, T+1, D) configurations and (K,) whether each world's below or grasp start was left
    coplanar (crowded: another block in the way)."""
    k = env.num_envs
    obs, _ = env.reset(seed=seeds, options={"goals": goals})
    none, no_stack = np.zeros(0, dtype=np.int64), np.zeros((0, env.n_blocks), dtype=np.int64)
    crowded = np.zeros(k, dtype=bool)
    kind, height = parse_start(start)
    if kind == "held":
        obs = env.arrange_starts(np.arange(k), upper, none, no_stack)
    elif kind in ("below", "grasp"):
        rows = np.arange(k)
        others = env.blocks_under_gripper(rows) if kind == "below" else env.blocks_in_open_fingers(rows)
        others[rows, upper] = False
        free = np.flatnonzero(~others.any(axis=1))
        crowded[rows] = True
        crowded[free] = False
        placed: dict[str, np.ndarray] = {f"{kind}_rows": free, f"{kind}_blocks": upper[free]}
        if kind == "grasp":
            placed["grasp_heights"] = np.full(free.size, height)
        obs = env.arrange_starts(none, none, none, no_stack, **placed)
    observations = np.empty((k, steps + 1, obs["observation"].shape[1]), dtype=np.float32)
    achieved = np.empty((k, steps + 1, env.layout.dim), dtype=np.int8)
    observations[:, 0], achieved[:, 0] = obs["observation"], obs["achieved_goal"]
    for t in range(steps):
        action = act(obs["observation"], obs["achieved_goal"], obs["desired_goal"])
        obs, _, _, _, _ = env.step(action)
        observations[:, t + 1], achieved[:, t + 1] = obs["observation"], obs["achieved_goal"]
    return observations, achieved, crowded


def summarise(
    observations: np.ndarray, achieved: np.ndarray, goals: np.ndarray, upper: np.ndarray, n_blocks: int
) -> dict[str, Any]:
    """Shares over rollouts of the approach / opening / grasp / lift / goal chain for the upper block."""
    k, steps = observations.shape[0], observations.shape[1] - 1
    rows = np.arange(k)
    block = block_positions(observations, n_blocks)[rows, :, upper]  # (K, T+1, 3)
    dist = np.linalg.norm(observations[..., :3] - block, axis=-1)
    opening = observations[..., 3:5].sum(axis=-1)
    holding = held_blocks(observations, n_blocks)[rows, :, upper]  # (K, T+1)
    height = block[..., 2] - BLOCK_REST_Z
    xy = observations[..., :2] - block[..., :2]
    near = dist <= NEAR
    in_goal = (achieved == goals[:, None]).all(axis=-1)  # (K, T+1)
    lifted = holding & (height >= LIFT_HEIGHT)
    out: dict[str, Any] = {
        "rollouts": int(k),
        "steps": int(steps),
        "approach": float(near.any(axis=1).mean()),
        "open_near": float((near & (opening > OPEN_WIDTH)).any(axis=1).mean()),
        "ever_hold": float(holding.any(axis=1).mean()),
        "hold_after_start": float(holding[:, 1:].any(axis=1).mean()),
        "lift": float(lifted.any(axis=1).mean()),
        "lift_after_start": float(lifted[:, 1:].any(axis=1).mean()),
        "end_goal": float(in_goal[:, -1].mean()),
        "ever_goal": float(in_goal[:, 1:].any(axis=1).mean()),
        "median_min_dist": float(np.median(dist.min(axis=1))),
        "median_final_dist": float(np.median(dist[:, -1])),
        "median_min_xy_dist": float(np.median(np.linalg.norm(xy, axis=-1).min(axis=1))),
        "median_min_grip_height": float(np.median(observations[..., 2].min(axis=1) - BLOCK_REST_Z)),
        "median_max_height_held": float(np.median(np.where(holding, height, 0.0).max(axis=1))),
        "hold_step0": float(holding[:, 0].mean()),
        "mean_opening_near": float(opening[near].mean()) if near.any() else float("nan"),
        "mean_opening": float(opening.mean()),
    }
    kept = np.logical_and.accumulate(holding, axis=1)  # held at every step so far
    for t in (*KEEP_STEPS, steps):
        t = min(t, steps)
        out[f"kept_{t}"] = float(kept[:, t].mean())
        out[f"holding_at_{t}"] = float(holding[:, t].mean())
    out["kept_all"] = float(kept[:, -1].mean())
    return out


def run_batches(
    act: ActFn,
    goals: np.ndarray,
    upper: np.ndarray,
    seeds: np.ndarray,
    start: str,
    steps: int,
    n_blocks: int,
    worlds: int,
    envs: dict[int, FetchManipulateVectorEnv],
    before_batch: Callable[[int], None] | None = None,
    on_table_z: float = ON_TABLE_Z,
) -> dict[str, Any]:
    """All rollouts in batches of at most ``worlds`` worlds (perceiving ``on_table`` up to ``on_table_z``);
    summarised together."""
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for first in range(0, goals.shape[0], worlds):
        end = min(first + worlds, goals.shape[0])
        size = end - first
        if size not in envs:
            envs[size] = FetchManipulateVectorEnv(
                size, n_blocks=n_blocks, num_threads=1, on_table_z=on_table_z
            )
        if before_batch is not None:
            before_batch(first)
        parts.append(
            rollout(envs[size], act, goals[first:end], upper[first:end], seeds[first:end], start, steps)
        )
    observations = np.concatenate([p[0] for p in parts])
    achieved = np.concatenate([p[1] for p in parts])
    return {
        **summarise(observations, achieved, goals, upper, n_blocks),
        "crowded": int(sum(p[2].sum() for p in parts)),
    }


def horizon(run: LoadedRun) -> tuple[int, str]:
    """Steps the run's evaluation gives one goal: ``rollout_length`` (planner) or ``eval_direct_steps``."""
    trainer: Any = run.trainer  # the Fetch trainer (the Trainer protocol has no settings)
    s = trainer.settings
    if s.eval_protocol == "direct":
        return int(s.eval_direct_steps), "eval_direct_steps (direct evaluation)"
    return int(s.rollout_length), "rollout_length (one planner sub-goal rollout)"


def perceived_on_table_z(run: LoadedRun) -> float:
    """The ``on_table`` threshold the run's agent perceives with (``trainer.perceived_on_table_z``)."""
    trainer: Any = run.trainer  # the Fetch trainer (the Trainer protocol has no settings)
    value = trainer.settings.perceived_on_table_z
    return ON_TABLE_Z if value is None else float(value)


def random_act(seed: int) -> ActFn:
    """Uniform actions in [-1, 1] from a seeded generator."""
    rng = np.random.default_rng(seed)

    def act(obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=(obs.shape[0], 4)).astype(np.float32)

    return act


def probe_run(
    run_dir: Path,
    args: argparse.Namespace,
    random_cache: dict[tuple[int, int, str, float], dict[str, Any]],
) -> dict[str, Any]:
    """Copy, load and probe one run; returns its results."""
    with loaded_copy(run_dir) as (run, rows):
        trainer: Any = run.trainer
        n_blocks = int(trainer.settings.n_blocks)
        steps, steps_from = horizon(run)
        on_table_z = perceived_on_table_z(run)
        if args.steps is not None:
            steps, steps_from = args.steps, "--steps"
        row = metrics_row(rows, run.epoch)
        info: dict[str, Any] = {
            "run_dir": str(run_dir),
            "checkpoint_epoch": run.epoch,
            "metrics_epoch": int(row["epoch"]) if row else None,
            "env_steps": int(float(row["env_steps"])) if row else None,
            "metrics_sr_S2": float(row["sr/S2"]) if row and "sr/S2" in row else None,
            "metrics_sr_C1": float(row["sr/C1"]) if row and "sr/C1" in row else None,
            "n_blocks": n_blocks,
            "steps": steps,
            "steps_from": steps_from,
            "eval_protocol": trainer.settings.eval_protocol,
            "on_table_z": on_table_z,
        }
        name, members = stack_goals(n_blocks)
        picks, seeds = spread_goals(members.shape[0], args.rollouts, args.seed)
        goals = members[picks]
        upper = upper_blocks(goals, n_blocks)
        info["goal_class"] = name
        envs: dict[int, FetchManipulateVectorEnv] = {}
        agent = trainer.agent

        def reseed_agent(offset: int) -> None:
            reseed_policy(agent, args.seed + offset)

        acts: dict[str, ActFn] = {
            "deterministic": trainer.act_deterministic,
            "stochastic": trainer.act,
        }
        results: dict[str, dict[str, Any]] = {}
        try:
            for policy in POLICIES:
                for start in start_names(args.starts, args.grasp_heights):
                    began = time.perf_counter()
                    key = (n_blocks, steps, start, on_table_z)
                    if policy == "random" and key in random_cache:
                        results[f"{policy}/{start}"] = random_cache[key]
                        print(f"  {run_dir.name}: {policy}/{start} (reused)", flush=True)
                        continue
                    act = random_act(args.seed + 1) if policy == "random" else acts[policy]
                    numbers = run_batches(
                        act,
                        goals,
                        upper,
                        seeds,
                        start,
                        steps,
                        n_blocks,
                        args.worlds,
                        envs,
                        reseed_agent if policy == "stochastic" else None,
                        on_table_z,
                    )
                    results[f"{policy}/{start}"] = numbers
                    if policy == "random":
                        random_cache[key] = numbers
                    print(
                        f"  {run_dir.name}: {policy}/{start}: approach {numbers['approach']:.2f} "
                        f"open {numbers['open_near']:.2f} hold {numbers['ever_hold']:.2f} "
                        f"lift {numbers['lift']:.2f} goal {numbers['end_goal']:.2f} "
                        f"({time.perf_counter() - began:.0f} s)",
                        flush=True,
                    )
        finally:
            for env in envs.values():
                env.close()
    return {**info, "results": results}


COLUMNS: tuple[tuple[str, str], ...] = (
    ("approach", "≤3 cm"),
    ("open_near", "open ≤3 cm"),
    ("ever_hold", "hold"),
    ("hold_after_start", "hold t≥1"),
    ("lift", "lift"),
    ("end_goal", "end S2"),
    ("ever_goal", "S2 any"),
    ("median_min_dist", "med min d (m)"),
    ("median_min_xy_dist", "med min xy d (m)"),
    ("median_min_grip_height", "med min grip h (m)"),
)


def table_header(keys: list[str], numbers: list[str]) -> list[str]:
    """The two header lines of a Markdown table: ``keys`` columns left-aligned, ``numbers`` right-aligned."""
    return [
        "| " + " | ".join([*keys, *numbers]) + " |",
        "|" + "---|" * len(keys) + "---:|" * len(numbers),
    ]


def markdown(report: dict[str, Any]) -> str:
    """Readable tables, one per run."""
    lines = [
        "# Grasp probe: approach -> open -> grasp -> lift towards S2",
        "",
        f"Command: `{report['command']}`  ",
        f"Commit: `{report['commit']}`, seed {report['seed']}, {report['rollouts']} rollouts per cell "
        f"(goals split evenly over the S2 configurations; the same starts and goals for every policy).",
        "",
        f"Upper block = the goal's block on top. ≤3 cm: grip site within {NEAR} m of it at some step; open "
        f"≤3 cm: also fingers summed > {OPEN_WIDTH:.3f} m there; hold: held_blocks true at some step (t≥1: "
        f"after the start); lift: held and ≥ {LIFT_HEIGHT} m above rest; end S2: last configuration = goal; "
        "med min: medians over rollouts of the smallest grip-to-block distance (3-D, horizontal) and of "
        "the grip site's lowest height above a resting block's centre. "
        "Held starts put the upper block in the closed gripper at the initial grip site (about 0.11 m above "
        "rest, so lift is true at step 0); kept t: held at every step 0..t. Below starts put it on the table "
        "right below the grip site (fingers closed, as reset); grasp starts put it between the open fingers "
        "of the gripper lowered to the table (grasp@h: the open fingers h m higher, over it); a world with "
        "another block in the way stays coplanar (counted below each table).",
        "",
    ]
    for run in report["runs"]:
        lines += [
            f"## {Path(run['run_dir']).name}",
            "",
            f"Checkpoint epoch {run['checkpoint_epoch']}, {run['env_steps']} env steps (metrics.csv row of "
            f"epoch {run['metrics_epoch']}: sr/S2 {run['metrics_sr_S2']}, sr/C1 {run['metrics_sr_C1']}); "
            f"{run['steps']} steps per rollout ({run['steps_from']}).",
            "",
            *table_header(["policy", "start"], [label for _, label in COLUMNS]),
        ]
        for key, numbers in run["results"].items():
            policy, start = key.split("/")
            cells = [
                f"{numbers[name]:.3f}" if name.startswith("median") else f"{numbers[name]:.2f}"
                for name, _ in COLUMNS
            ]
            lines.append(f"| {policy} | {start} | " + " | ".join(cells) + " |")
        crowded = {
            key: numbers["crowded"]
            for key, numbers in run["results"].items()
            if parse_start(key.split("/")[1])[0] in ("below", "grasp")
        }
        if crowded:
            counts = ", ".join(f"{key} {n}" for key, n in crowded.items())
            lines += ["", f"Below and grasp starts left coplanar (another block in the way): {counts}."]
        steps = run["steps"]
        held = [p for p in POLICIES if f"{p}/held" in run["results"]]
        if held:
            lines += ["", "Held starts, share still holding (held at every step so far):", ""]
            keep = [t for t in (0, *KEEP_STEPS) if t < steps]
            lines.append("| policy | " + " | ".join(f"kept {t}" for t in (*keep[1:], steps)) + " | end S2 |")
            lines.append("|---|" + "---:|" * (len(keep) + 1))
        for policy in held:
            numbers = run["results"][f"{policy}/held"]
            cells = [f"{numbers[f'kept_{t}']:.2f}" for t in (*keep[1:], steps)]
            lines.append(f"| {policy} | " + " | ".join(cells) + f" | {numbers['end_goal']:.2f} |")
        lines.append("")
    return "\n".join(lines)


def git_commit() -> str:
    """``git rev-parse --short HEAD`` of the repository holding this script."""
    try:
        done = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return done.stdout.strip()


def probe_parser(doc: str, out: str) -> argparse.ArgumentParser:
    """A probe's parser with the arguments every probe takes: run directories, ``--seed``, ``--out``."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+", type=Path, help="run directories (read only)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path(f"benchmarks/results/fetch_lifting/{out}"))
    return parser


def run_identity(run_dir: Path, epoch: int, row: dict[str, str]) -> dict[str, Any]:
    """The first keys of a probed run's report: its directory, checkpoint epoch and env steps."""
    return {
        "run_dir": str(run_dir),
        "checkpoint_epoch": epoch,
        "env_steps": int(float(row["env_steps"])) if row else None,
    }


def write_report(
    script: str,
    argv: list[str] | None,
    fields: dict[str, Any],
    runs: list[dict[str, Any]] | None,
    out: Path,
    markdown: Callable[[dict[str, Any]], str],
) -> None:
    """``out``.json and ``out``.md of a probe: the command that ran it, this commit, ``fields``, the runs
    (None: a probe of no run, whose ``fields`` hold its results)."""
    command = f"python benchmarks/{script} " + " ".join(sys.argv[1:] if argv is None else argv)
    report = {"command": command.strip(), "commit": git_commit(), **fields}
    if runs is not None:
        report["runs"] = runs
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(report, indent=2) + "\n")
    out.with_suffix(".md").write_text(markdown(report))
    print(f"wrote {out.with_suffix('.md')}")


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, probe every run, write the JSON and Markdown reports."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+", type=Path, help="run directories (read only)")
    parser.add_argument("--rollouts", type=int, default=200, help="rollouts per policy and start type")
    parser.add_argument("--worlds", type=int, default=200, help="worlds stepped together")
    parser.add_argument("--steps", type=int, default=None, help="override the run's evaluation horizon")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--starts", nargs="+", choices=START_TYPES, default=list(START_TYPES), help="start types to probe"
    )
    parser.add_argument(
        "--grasp-heights",
        nargs="+",
        type=float,
        default=[0.0],
        help="grip heights (m) above the block's centre of the probed grasp starts",
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/fetch_lifting/grasp_probe"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    report: dict[str, Any] = {
        "command": " ".join(["python", *sys.argv]) if argv is None else " ".join(["probe_grasp.py", *argv]),
        "commit": git_commit(),
        "seed": args.seed,
        "rollouts": args.rollouts,
        "near_m": NEAR,
        "open_width_m": OPEN_WIDTH,
        "lift_height_m": LIFT_HEIGHT,
        "runs": [],
    }
    random_cache: dict[tuple[int, int, str, float], dict[str, Any]] = {}
    for run_dir in args.run_dirs:
        began = time.perf_counter()
        print(f"{run_dir}: probing", flush=True)
        report["runs"].append(probe_run(run_dir, args, random_cache))
        print(f"{run_dir}: done in {time.perf_counter() - began:.0f} s", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    json_path, md_path = Path(f"{args.out}.json"), Path(f"{args.out}.md")
    json_path.write_text(json.dumps(report, indent=2) + "\n")
    md_path.write_text(markdown(report))
    print(f"wrote {json_path} and {md_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
