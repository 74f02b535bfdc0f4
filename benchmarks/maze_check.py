"""The maze check M1 (docs/mazes.md §5.3), "first room vs whole maze", and the numpy -> MuJoCo transfer check.

Four Rooms, p = 0 vs p = 0.1, 3 seeds each, 10 epochs of 4 000 mini-episodes (preset
``maze-four-rooms-p0`` / ``-p10``, paper scale), two runs at a time (one per core). Pass if

1. every p = 0 run keeps coverage <= 0.325 at every epoch and global SR <= 0.45 at every epoch;
2. every p = 0.1 run reaches coverage 1.0 by epoch 6 and a mean global SR >= 0.9 over epochs 8-10;
3. (M1.3) final coverage(p = 0.1) - coverage(p = 0) >= 0.6 for every pair of seeds;
4. transfer: the final p = 0.1 seed-0 policy evaluated on the MuJoCo backend scores within 0.05 global SR
   of its numpy score (same checkpoint, same protocol, zero velocity observations on both).

Writes ``benchmarks/results/maze_check.md`` (+ ``maze_check.csv`` per-epoch numbers, ``maze_check.json``
and the report figures ``maze_check_*.png``); the run directories go under ``--runs``
(default ``runs/maze-check``, not committed).

    python benchmarks/maze_check.py                 # the check (about 6-20 min on 2 loaded cores)
    python benchmarks/maze_check.py --skip-runs     # re-derive the results from existing runs
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
PRESETS = {0.0: "maze-four-rooms-p0", 0.1: "maze-four-rooms-p10"}
SEEDS = (0, 1, 2)
EPOCHS = 10


def run_one(preset: str, seed: int, epochs: int, root: str) -> tuple[str, int, float]:
    """One run in its own process; returns (preset, seed, wall seconds)."""
    from hme.config.presets import resolve
    from hme.train.runner import run

    out = Path(root) / f"{preset}-s{seed}"
    if out.exists():
        shutil.rmtree(out)
    start = time.perf_counter()
    run(resolve(preset, "paper", seed=seed, epochs=epochs), out, progress=False)
    return preset, seed, time.perf_counter() - start


def read_rows(run_dir: Path) -> list[dict[str, float]]:
    from hme.train.run_dir import read_metrics

    return read_metrics(run_dir / "metrics.csv")


def judge(runs: dict[tuple[float, int], list[dict[str, float]]]) -> dict[str, object]:
    """The pass/fail criteria on the per-epoch rows (epoch 0 = before training is ignored)."""
    verdict: dict[str, object] = {}
    p0 = {seed: [r for r in rows if r["epoch"] >= 1] for (p, seed), rows in runs.items() if p == 0.0}
    p10 = {seed: [r for r in rows if r["epoch"] >= 1] for (p, seed), rows in runs.items() if p == 0.1}
    verdict["p0_coverage_max"] = {s: max(r["coverage"] for r in rows) for s, rows in p0.items()}
    verdict["p0_sr_max"] = {s: max(r["global_sr"] for r in rows) for s, rows in p0.items()}
    verdict["p0_pass"] = all(
        verdict["p0_coverage_max"][s] <= 0.325 + 1e-9 and verdict["p0_sr_max"][s] <= 0.45 + 1e-9 for s in p0
    )
    first_full = {}
    for s, rows in p10.items():
        full = [int(r["epoch"]) for r in rows if r["coverage"] >= 1.0 - 1e-9]
        first_full[s] = min(full) if full else None
    verdict["p10_first_full_coverage_epoch"] = first_full
    verdict["p10_sr_mean_8_10"] = {
        s: sum(r["global_sr"] for r in rows if 8 <= r["epoch"] <= 10)
        / max(1, sum(8 <= r["epoch"] <= 10 for r in rows))
        for s, rows in p10.items()
    }
    verdict["p10_pass"] = all(
        first_full[s] is not None and first_full[s] <= 6 and verdict["p10_sr_mean_8_10"][s] >= 0.9
        for s in p10
    )
    final0 = {s: rows[-1]["coverage"] for s, rows in p0.items()}
    final10 = {s: rows[-1]["coverage"] for s, rows in p10.items()}
    verdict["pairwise_coverage_gap_min"] = min(b - a for a in final0.values() for b in final10.values())
    verdict["pairwise_pass"] = verdict["pairwise_coverage_gap_min"] >= 0.6
    return verdict


FIRST_ROOM_AND_DOORWAYS = frozenset({1, 2, 3, 7, 8, 9, 14, 15, 16, 10, 20, 11, 23})
"""M1.1: room 1, its doorways 10 and 20 and the first cell past each (11, 23), reference numbering."""


def final_nodes(run_dir: Path) -> list[int]:
    """The agent graph's nodes (cell ids) in the run's latest checkpoint."""
    from hme.train.run_dir import load_checkpoint

    state = load_checkpoint(run_dir / "checkpoints" / "latest.pt")
    return sorted(int(n) for n in state["trainer"]["graph"]["nodes"])


def transfer_check(run_dir: Path) -> dict[str, float]:
    """Evaluate the final checkpoint of ``run_dir`` on both backends (fresh evaluation of each)."""
    from hme.train.runner import evaluate_run

    numpy_sr = evaluate_run(run_dir, {"backend": "numpy"})["metrics"]["global_sr"]
    start = time.perf_counter()
    mujoco_sr = evaluate_run(run_dir, {"backend": "mujoco"})["metrics"]["global_sr"]
    return {
        "numpy_sr": numpy_sr,
        "mujoco_sr": mujoco_sr,
        "difference": abs(numpy_sr - mujoco_sr),
        "pass": abs(numpy_sr - mujoco_sr) <= 0.05,
        "mujoco_eval_s": time.perf_counter() - start,
    }


def write_results(root: Path, runs, walls, total_wall, loads, verdict, transfer) -> None:
    from hme.fingerprint import cpu_model, machine_fingerprint

    RESULTS.mkdir(parents=True, exist_ok=True)
    with open(RESULTS / "maze_check.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(
            [
                "p",
                "seed",
                "epoch",
                "coverage",
                "global_sr",
                "episodes",
                "env_steps",
                "social_fraction",
                "wall_s",
            ]
        )
        for (p, seed), rows in sorted(runs.items()):
            for r in rows:
                writer.writerow(
                    [
                        p,
                        seed,
                        int(r["epoch"]),
                        r.get("coverage"),
                        r.get("global_sr"),
                        int(r.get("episodes", 0)),
                        int(r.get("env_steps", 0)),
                        r.get("social_fraction", ""),
                        round(r["wall_s"], 1),
                    ]
                )
    all_pass = bool(
        verdict["p0_pass"] and verdict["p10_pass"] and verdict["pairwise_pass"] and transfer["pass"]
    )
    summary = {
        "verdict": verdict,
        "transfer": transfer,
        "walls_s": {f"{p}-s{s}": w for (p, s), w in walls.items()},
        "total_wall_s": total_wall,
        "loadavg": loads,
        "pass": all_pass,
        "machine": f"{platform.machine()} {cpu_model()} {os.cpu_count()} cores",
    }
    (RESULTS / "maze_check.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    lines = [
        "# Maze check M1: Four Rooms, p = 0 vs p = 0.1, 3 seeds, 10 epochs of 4 000 mini-episodes",
        "",
        "Command: `python benchmarks/maze_check.py` (presets `maze-four-rooms-p0` / `maze-four-rooms-p10`, "
        "scale paper, numpy backend, two runs at a time).",
        f"Machine: {platform.machine()}, {cpu_model()}, {os.cpu_count()} cores, shared with other jobs; "
        f"/proc/loadavg before / after: `{loads[0]}` / `{loads[1]}`; machine fingerprint "
        f"`{machine_fingerprint()}` (`hme fingerprint`: the rows repeat bit for bit on machines with the "
        "same one; elsewhere the verdict over seeds is what carries over).",
        f"Total wall time for the six runs: **{total_wall / 60:.1f} min**; per run: "
        + ", ".join(f"p={p} s{s} {w:.0f} s" for (p, s), w in sorted(walls.items()))
        + ".",
        "Seconds per epoch (mean over the runs' epochs, two runs sharing the 2 cores): "
        + ", ".join(
            f"{phase} {phase_mean(runs, phase):.1f}" for phase in ("collect", "update", "graph", "eval")
        )
        + ". One run alone on a quiet machine takes about 10 s per epoch (collect 6 s, update 4 s).",
        "",
        f"## Verdict: {'PASS' if all_pass else 'FAIL'}",
        "",
        "| criterion | result | pass |",
        "|---|---|---|",
        f"| p = 0: coverage <= 0.325 and global SR <= 0.45 at every epoch | max coverage per seed "
        f"{fmt(verdict['p0_coverage_max'])}, max SR {fmt(verdict['p0_sr_max'])} | {verdict['p0_pass']} |",
        f"| p = 0.1: coverage 1.0 by epoch 6, mean SR over epochs 8-10 >= 0.9 | first full-coverage epoch "
        f"{verdict['p10_first_full_coverage_epoch']}, mean SR 8-10 {fmt(verdict['p10_sr_mean_8_10'])} | "
        f"{verdict['p10_pass']} |",
        f"| final coverage gap p=0.1 - p=0 >= 0.6 for every seed pair | min gap "
        f"{verdict['pairwise_coverage_gap_min']:.3f} | {verdict['pairwise_pass']} |",
        "| p = 0 nodes within room 1, doorways 10/20 and cells 11/23 (M1.1, final graph) | "
        + "; ".join(f"s{s}: {n}" for s, n in verdict["p0_final_nodes"].items())
        + f" | {verdict['p0_nodes_in_first_room']} |",
        "| MuJoCo transfer (p = 0.1 seed 0, final policy) within 0.05 SR | "
        f"numpy {transfer['numpy_sr']:.3f}, "
        f"MuJoCo {transfer['mujoco_sr']:.3f} | {transfer['pass']} |",
        "",
        "## Per epoch (coverage / global SR)",
        "",
        "| run | " + " | ".join(str(e) for e in range(0, EPOCHS + 1)) + " |",
        "|---|" + "---|" * (EPOCHS + 1),
    ]
    for (p, seed), rows in sorted(runs.items()):
        cells = [
            f"{r.get('coverage', float('nan')):.3f} / {r.get('global_sr', float('nan')):.3f}" for r in rows
        ]
        lines.append(f"| p={p} s{seed} | " + " | ".join(cells) + " |")
    figures = sorted(RESULTS.glob("maze_check_*.png"))
    if figures:
        lines += ["", "## Figures (`hme report` on the runs)", ""]
        lines += [f"![{f.stem}]({f.name})" for f in figures]
    (RESULTS / "maze_check.md").write_text("\n".join(lines) + "\n")


def phase_mean(runs: dict, phase: str) -> float:
    values = [
        r[f"profile/{phase}"]
        for rows in runs.values()
        for r in rows
        if f"profile/{phase}" in r and r["epoch"] > 0
    ]
    return sum(values) / max(1, len(values))


def fmt(values: dict) -> str:
    return "{" + ", ".join(f"s{k}: {v:.3f}" for k, v in sorted(values.items())) + "}"


def copy_figures(root: Path) -> None:
    from hme.experiments.report import write_report

    try:
        report = write_report(root, reference=PRESETS[0.0])
    except Exception as error:  # the figures are a bonus; the verdict does not depend on them
        print(f"report failed: {error!r}")
        return
    for old in RESULTS.glob("maze_check_*.png"):
        old.unlink()
    for png in report.parent.glob("*.png"):
        if png.name.startswith(("fig", "maze")) or png.name in ("curve_global_sr.png", "curve_coverage.png"):
            shutil.copy(png, RESULTS / f"maze_check_{png.name}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=Path("runs/maze-check"))
    parser.add_argument("--skip-runs", action="store_true", help="use the existing run directories")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    root = args.runs
    root.mkdir(parents=True, exist_ok=True)
    loads = [Path("/proc/loadavg").read_text().strip()]
    walls: dict[tuple[float, int], float] = {}
    start = time.perf_counter()
    if not args.skip_runs:
        jobs = [(PRESETS[p], seed) for seed in SEEDS for p in (0.1, 0.0)]
        with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(run_one, preset, seed, EPOCHS, str(root)) for preset, seed in jobs]
            for future in futures:
                preset, seed, wall = future.result()
                p = next(k for k, v in PRESETS.items() if v == preset)
                walls[(p, seed)] = wall
                print(f"done {preset} seed {seed}: {wall:.0f} s", flush=True)
    total_wall = time.perf_counter() - start
    runs = {
        (p, seed): read_rows(root / f"{preset}-s{seed}") for p, preset in PRESETS.items() for seed in SEEDS
    }
    if args.skip_runs:
        walls = {key: rows[-1]["wall_s"] for key, rows in runs.items()}
        previous = RESULTS / "maze_check.json"
        total_wall = json.loads(previous.read_text())["total_wall_s"] if previous.is_file() else float("nan")
    verdict = judge(runs)
    nodes = {seed: final_nodes(root / f"{PRESETS[0.0]}-s{seed}") for seed in SEEDS}
    verdict["p0_final_nodes"] = nodes
    verdict["p0_nodes_in_first_room"] = all(set(n) <= FIRST_ROOM_AND_DOORWAYS for n in nodes.values())
    transfer = transfer_check(root / f"{PRESETS[0.1]}-s0")
    loads.append(Path("/proc/loadavg").read_text().strip())
    if args.skip_runs and (RESULTS / "maze_check.json").is_file():
        loads = json.loads((RESULTS / "maze_check.json").read_text()).get("loadavg", loads)
    copy_figures(root)
    write_results(root, runs, walls, total_wall, loads, verdict, transfer)
    print((RESULTS / "maze_check.md").read_text())


if __name__ == "__main__":
    main()
