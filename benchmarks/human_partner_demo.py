"""A Four Rooms p = 10 % run taught entirely through the human partner's page by a scripted browser.

Starts ``hme train --preset maze-four-rooms-p10 --partner human`` as a subprocess, opens the printed address
in headless Chromium (Debian's ``/usr/bin/chromium`` and ``/usr/bin/chromedriver``, Selenium offline) and
answers every query the page shows with the simulated partner's rule (``hme.partners.maze``):

* frontier query: a cell drawn uniformly among the cells the page offers (the partner's reachable
  stepping stones, else its reachable terminal nodes);
* beyond query: a chain built cell by cell, each drawn uniformly among the cells the page offers next
  (an oracle neighbour of the previous cell, not in the chain, with no agent edge from the frontier),
  until the page enables *Send* (the chain has ``beyond_chain_length`` cells or no cell fits).

The draws come from a seeded ``numpy`` generator (``--choice-seed``). Each choice is read from the page's
green outlines and clicked on the page (a DOM click event on the cell's SVG rectangle, then on *Send*), so
the page's own handlers build and post the answer. After the run, ``metrics.csv`` is checked
(``fallback_answers`` = 0, ``human_answers`` = the answers the browser sent, the answer log = the clicks)
and coverage per epoch is compared with the simulated partner's seeds in ``results/maze_check.csv``.

Writes ``results/human_partner_demo/``: ``README.md``, ``metrics.csv``, ``config.json`` and
``human_answers.jsonl`` (or a summary of it when it is large). Checkpoints stay in the run directory.

    python benchmarks/human_partner_demo.py --epochs 5 --run-dir runs/human_partner_demo
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "human_partner_demo"
BAND_CSV = HERE / "results" / "maze_check.csv"
CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
PRESET = "maze-four-rooms-p10"
LOG_LIMIT = 1_000_000
"""Bytes of ``human_answers.jsonl`` copied as is; a larger log is summarised."""

# One round trip per click: read the offered cells, click the drawn one, say what was clicked.
STEP_JS = """
const [query, u] = arguments;
if ((document.body.dataset.query || "") !== query) return {gone: true};
const send = document.getElementById("send");
if (document.body.dataset.kind === "beyond" && !send.disabled) return {complete: true};
const options = Array.from(document.querySelectorAll("rect.cell.option"));
if (!options.length) return {none: true};
const cells = options.map((o) => Number(o.getAttribute("data-cell")));
const pick = Math.min(options.length - 1, Math.floor(u * options.length));
options[pick].dispatchEvent(new MouseEvent("click", {bubbles: true, cancelable: true, view: window}));
return {cell: cells[pick], options: cells};
"""
SEND_JS = """
const send = document.getElementById("send");
if (send.disabled) return false;
send.click();
return true;
"""
STATE_JS = """
return {query: document.body.dataset.query || "", kind: document.body.dataset.kind || "",
        error: document.getElementById("error").textContent,
        status: document.getElementById("status").textContent};
"""


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def start_browser() -> Any:
    """Headless Chromium through Debian's chromedriver, offline."""
    os.environ["SE_OFFLINE"] = "true"
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for argument in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1300,1000"):
        options.add_argument(argument)
    return webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=options)


class Train:
    """``hme train`` in a subprocess; its stderr is kept (and scanned for the page's address)."""

    def __init__(self, command: list[str], log: Path) -> None:
        self.command = command
        self.url: str | None = None
        self.lines: list[str] = []
        self._log = open(log, "w")  # noqa: SIM115 - closed in wait()
        self._out = open(log.with_suffix(".stdout"), "w")  # noqa: SIM115 - closed in wait()
        self.process = subprocess.Popen(command, stdout=self._out, stderr=subprocess.PIPE, text=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.lines.append(line)
            self._log.write(line)
            self._log.flush()
            found = re.search(r"human partner: open (\S+)", line)
            if found:
                self.url = found.group(1)

    def alive(self) -> bool:
        return self.process.poll() is None

    def wait(self, timeout: float | None = None) -> int:
        code = self.process.wait(timeout)
        self._reader.join(10)
        self._log.close()
        self._out.close()
        return code


def answer_query(driver: Any, query: str, kind: str, rng: np.random.Generator) -> dict[str, Any] | None:
    """Answer the open query ``query`` on the page with the simulated partner's rule; None if it closed."""
    chain: list[int] = []
    offered: list[int] = []
    while True:
        step = driver.execute_script(STEP_JS, query, float(rng.random()))
        if step.get("gone"):
            return None
        if kind == "frontier":
            if step.get("none"):
                return None
            return {"query": query, "kind": kind, "proposed": int(step["cell"]), "offered": [step["options"]]}
        if step.get("complete"):
            break
        if step.get("none"):
            time.sleep(0.02)  # the page has not drawn the query yet
            continue
        chain.append(int(step["cell"]))
        offered.append(len(step["options"]))
    if not driver.execute_script(SEND_JS):
        return None
    return {"query": query, "kind": kind, "proposed": chain, "offered": offered}


def drive(driver: Any, train: Train, rng: np.random.Generator) -> tuple[list[dict[str, Any]], list[str]]:
    """Answer every query until the run ends; the browser's answers and the page's refusals."""
    answers: list[dict[str, Any]] = []
    refusals: list[str] = []
    done: set[str] = set()
    while train.alive():
        try:
            state = driver.execute_script(STATE_JS)
        except Exception:  # the page may be between loads when the run stops
            time.sleep(0.2)
            continue
        query, kind = state["query"], state["kind"]
        if state["error"] and query in done:
            refusals.append(f"{query}: {state['error']}")
            done.discard(query)  # refused: the query stays open, answer it again
        if not query or query in done:
            time.sleep(0.02)
            continue
        started = time.perf_counter()
        answer = answer_query(driver, query, kind, rng)
        if answer is None:
            continue
        answer["browser_s"] = round(time.perf_counter() - started, 3)
        answer["time"] = datetime.now(UTC).isoformat(timespec="milliseconds")
        answers.append(answer)
        done.add(query)
        if len(answers) % 50 == 0:
            print(f"  {len(answers)} answers sent", flush=True)
    return answers, refusals


def band() -> dict[int, dict[str, tuple[float, float]]]:
    """The simulated partner's p = 0.1 seeds (maze_check): min and max coverage and SR per epoch."""
    with open(BAND_CSV) as handle:
        rows = [r for r in csv.DictReader(handle) if float(r["p"]) == 0.1]
    out: dict[int, dict[str, tuple[float, float]]] = {}
    for epoch in sorted({int(r["epoch"]) for r in rows}):
        at = [r for r in rows if int(r["epoch"]) == epoch]
        out[epoch] = {
            key: (min(float(r[key]) for r in at), max(float(r[key]) for r in at))
            for key in ("coverage", "global_sr")
        }
    return out


def summarise_log(lines: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts of the answer log when it is too large to keep."""
    chains = [len(line["proposed"]) for line in lines if line["kind"] == "beyond"]
    return {
        "lines": len(lines),
        "by_kind": dict(Counter(line["kind"] for line in lines)),
        "beyond_chain_lengths": dict(sorted(Counter(chains).items())),
        "first": lines[:3],
        "last": lines[-3:],
    }


def main(argv: list[str] | None = None) -> int:
    """Run the demonstration; exit status 0 when every check passes."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0, help="the run's seed")
    parser.add_argument("--choice-seed", type=int, default=0, help="seed of the browser's draws")
    parser.add_argument("--port", type=int, default=0, help="port of the page (0: a free one)")
    parser.add_argument("--run-dir", type=Path, default=Path("runs/human_partner_demo"))
    parser.add_argument("--wait-s", type=float, default=600.0, help="partner.wait_s")
    parser.add_argument("--max-human-answers", type=int, default=1_000_000, help="partner.max_human_answers")
    parser.add_argument("--results", type=Path, default=RESULTS)
    args = parser.parse_args(argv)

    run_dir: Path = args.run_dir
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    port = args.port or free_port()
    hme = shutil.which("hme") or "hme"
    command = [
        hme, "train", "--preset", PRESET, "--partner", "human", "--port", str(port),
        "--epochs", str(args.epochs), "--seed", str(args.seed), "--out", str(run_dir), "--no-progress",
        "--set", f"partner.wait_s={args.wait_s:g}",
        "--set", f"partner.max_human_answers={args.max_human_answers}",
    ]  # fmt: skip
    shown = " ".join(["hme", *command[1:]])
    load_before = Path("/proc/loadavg").read_text().strip()
    print(f"$ {shown}", flush=True)
    rng = np.random.default_rng(args.choice_seed)
    driver = start_browser()
    started = time.perf_counter()
    train = Train(command, run_dir.parent / f"{run_dir.name}.log")
    try:
        deadline = time.monotonic() + 600
        while train.url is None:
            if not train.alive() or time.monotonic() > deadline:
                raise RuntimeError("the run printed no page address:\n" + "".join(train.lines[-20:]))
            time.sleep(0.1)
        driver.get(train.url)
        print(f"page: {train.url}", flush=True)
        answers, refusals = drive(driver, train, rng)
    finally:
        code = train.wait(600)
        driver.quit()
    wall = time.perf_counter() - started
    load_after = Path("/proc/loadavg").read_text().strip()
    if code != 0:
        print("".join(train.lines[-30:]), file=sys.stderr)
        raise SystemExit(f"hme train exited with {code}")

    from hme.train.run_dir import read_metrics

    rows = read_metrics(run_dir / "metrics.csv")
    log_path = run_dir / "human_answers.jsonl"
    logged = [json.loads(line) for line in log_path.read_text().splitlines()] if log_path.exists() else []
    last = rows[-1]
    sent = {a["query"]: a for a in answers}
    clicked = [sent[line["query"]]["proposed"] if line["query"] in sent else None for line in logged]
    log_matches = [line["proposed"] for line in logged] == clicked
    reference = band()
    first_full = next((int(r["epoch"]) for r in rows if r["coverage"] >= 1 - 1e-9), None)
    within = {
        int(r["epoch"]): reference[int(r["epoch"])]["coverage"][0] - 1e-9
        <= r["coverage"]
        <= reference[int(r["epoch"])]["coverage"][1] + 1e-9
        for r in rows
        if int(r["epoch"]) in reference
    }
    checks = {
        "fallback_answers = 0": int(last["fallback_answers"]) == 0,
        "human_answers = answers the browser sent": int(last["human_answers"]) == len(answers),
        "answer log = the browser's answers, in order": len(logged) == len(answers) and log_matches,
        "no answer refused": not refusals,
        "coverage within the simulated partner's band at every epoch": all(within.values()),
    }
    summary = {
        "command": shown,
        "wall_s": wall,
        "exit": code,
        "load_before": load_before,
        "load_after": load_after,
        "answers": len(answers),
        "refusals": refusals,
        "first_full_coverage_epoch": first_full,
        "checks": checks,
        "coverage_within_band": within,
    }
    write_results(args.results, run_dir, rows, answers, logged, reference, summary, args)
    for name, ok in checks.items():
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    return 0 if all(checks.values()) else 1


def _f(value: float, digits: int = 3) -> str:
    return "" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else the machine type."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


def _n(row: dict[str, float], key: str) -> str:
    value = row.get(key, math.nan)
    return "" if math.isnan(value) else str(int(value))


def write_results(
    out: Path,
    run_dir: Path,
    rows: list[dict[str, float]],
    answers: list[dict[str, Any]],
    logged: list[dict[str, Any]],
    reference: dict[int, dict[str, tuple[float, float]]],
    summary: dict[str, Any],
    args: argparse.Namespace,
) -> None:
    """The results folder: README, metrics.csv, config.json and the answer log (or its summary)."""
    out.mkdir(parents=True, exist_ok=True)
    shutil.copy(run_dir / "metrics.csv", out / "metrics.csv")
    shutil.copy(run_dir / "config.json", out / "config.json")
    log_path = run_dir / "human_answers.jsonl"
    for stale in ("human_answers.jsonl", "human_answers_summary.json"):
        (out / stale).unlink(missing_ok=True)
    if log_path.exists() and log_path.stat().st_size <= LOG_LIMIT:
        shutil.copy(log_path, out / "human_answers.jsonl")
        log_file = "`human_answers.jsonl` (the run's answer log, as written)"
    else:
        (out / "human_answers_summary.json").write_text(json.dumps(summarise_log(logged), indent=1) + "\n")
        size = log_path.stat().st_size if log_path.exists() else 0
        log_file = (
            f"`human_answers_summary.json` (the run's answer log has {len(logged)} lines, "
            f"{size / 1e6:.1f} MB: counts by kind, beyond chain lengths, first and last lines)"
        )
    (out / "browser_answers.json").write_text(json.dumps(summary | {"answers": answers}, indent=0) + "\n")
    kinds = Counter(a["kind"] for a in answers)
    chain_lengths = Counter(len(a["proposed"]) for a in answers if a["kind"] == "beyond")
    browser_s = [a["browser_s"] for a in answers]
    cpu = cpu_model()
    lines = [
        "# Human partner demonstration: Four Rooms p = 10 %, every query answered through the page",
        "",
        f"Command: `python benchmarks/human_partner_demo.py --epochs {args.epochs} --seed {args.seed} "
        f"--choice-seed {args.choice_seed}`, which runs",
        "",
        "```bash",
        summary["command"],
        "```",
        "",
        "and answers every query in headless Chromium (Debian's `/usr/bin/chromium` through "
        "`/usr/bin/chromedriver`, Selenium offline). The browser follows the simulated partner's rule "
        "(`hme.partners.maze.MazeSocialPartner`): a frontier cell drawn uniformly among the cells the "
        "page outlines in green; a beyond chain built cell by cell, each drawn uniformly among the cells "
        "the page outlines next, until the page enables *Send*. The draws come from "
        f"`numpy.random.default_rng({args.choice_seed})`; each is clicked on the page (a DOM click event "
        "on the cell's rectangle, then *Send*), so the page's own code posts the answer. "
        f"`partner.wait_s={args.wait_s:g}` and `partner.max_human_answers={args.max_human_answers}` make "
        "sure no query falls back to the simulated partner; no learning setting is changed.",
        "",
        f"Machine: {platform.machine()} VM ({cpu}), {os.cpu_count()} cores, shared with other jobs (two "
        "learning runs and a CI run); `/proc/loadavg` before / after: "
        f"`{summary['load_before']}` / `{summary['load_after']}`. Date: "
        f"{datetime.now(UTC).strftime('%Y-%m-%d')} (UTC).",
        f"Wall time: **{summary['wall_s'] / 60:.1f} min** (browser start to run end), "
        f"{len(answers)} answers sent ({kinds.get('frontier', 0)} frontier, "
        f"{kinds.get('beyond', 0)} beyond); "
        f"browser time per answer: median {np.median(browser_s) if browser_s else math.nan:.2f} s, "
        f"max {max(browser_s, default=math.nan):.2f} s (reading the offered cells and clicking, without "
        "the wait for the next query). Beyond chain lengths: "
        + ", ".join(f"{n} cells x {c}" for n, c in sorted(chain_lengths.items()))
        + ".",
        "",
        "## Checks",
        "",
        "| check | result |",
        "|---|---|",
    ]
    lines += [f"| {name} | {'PASS' if ok else 'FAIL'} |" for name, ok in summary["checks"].items()]
    if summary["refusals"]:
        lines += ["", "Refused answers: " + "; ".join(summary["refusals"][:10])]
    lines += [
        "",
        "## Per epoch",
        "",
        "Band: min-max over the simulated partner's three p = 0.1 seeds of `maze_check.md` at the same "
        "epoch. `human_answers`, `fallback_answers`, social episodes and wall time count from the start "
        "of the run (metrics.csv). Once every cell is known the partner is off "
        "(`partner_off_when_covered`), so no query is asked after full coverage.",
        "",
        "| epoch | episodes | coverage | band | global SR | band | human_answers | fallback_answers | "
        "social episodes | wall since start (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        e = int(r["epoch"])
        ref = reference.get(e, {"coverage": (math.nan,) * 2, "global_sr": (math.nan,) * 2})
        cov, sr = ref["coverage"], ref["global_sr"]
        lines.append(
            f"| {e} | {int(r['episodes'])} | {_f(r['coverage'])} | {_f(cov[0])}-{_f(cov[1])} | "
            f"{_f(r['global_sr'])} | {_f(sr[0])}-{_f(sr[1])} | {_n(r, 'human_answers')} | "
            f"{_n(r, 'fallback_answers')} | {_n(r, 'social_episodes')} | "
            f"{_f(r['wall_s'], 1)} |"
        )
    full = summary["first_full_coverage_epoch"]
    sr_in = [
        int(r["epoch"])
        for r in rows
        if int(r["epoch"]) in reference
        and reference[int(r["epoch"])]["global_sr"][0] - 1e-9
        <= r["global_sr"]
        <= reference[int(r["epoch"])]["global_sr"][1] + 1e-9
    ]
    late = [r["global_sr"] for r in rows if 8 <= int(r["epoch"]) <= 10]
    lines += [
        "",
        f"First epoch with full coverage: {full if full is not None else 'not reached'} "
        "(simulated partner's seeds: 4, 4, 3). Global SR within the band at "
        f"{len(sr_in)} of {len(rows)} epochs"
        + (f"; mean global SR over epochs 8-10: {np.mean(late):.3f} (seeds: 0.983-1.000)." if late else "."),
        "",
        "## Files",
        "",
        "* `metrics.csv`, `config.json`: the run's, as written (checkpoints are not kept here).",
        f"* {log_file}.",
        "* `browser_answers.json`: what the browser clicked for each query (cells, number of offered cells "
        "per step, seconds), the checks and the command.",
    ]
    (out / "README.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
