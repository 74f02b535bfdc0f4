"""``hme sweep --backend ray`` against a real Ray head started here, compared with the local pool.

The head is started by this module (``ray start --head --block`` in a new session, its own temp dir and
ports, a token of its own) and stopped by killing the processes of that session, never by ``ray stop``,
which would end every Ray process of the machine. Runs are tiny maze runs with ``--epochs 2``.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hme.cli import COMMAND_MODULES, app
from hme.experiments.sweep import LocalProcessBackend, sweep
from hme.experiments.sweep_ray import RAY_INSTALL, default_cpus
from hme.train.run_dir import read_metrics, read_status

for _module in COMMAND_MODULES:
    importlib.import_module(_module)

PRESET = "maze-corridor-p10"
SWEEP_ARGS = ["sweep", "--presets", PRESET, "--seeds", "2", "--scale", "tiny", "--epochs", "2"]
#: A loopback address Ray keeps as the node's address (it replaces 127.0.0.1 by the machine's own one).
HEAD_IP = "127.0.0.2"
START_TIMEOUT_S = 240.0
RESULT_LINE = re.compile(rf"\b(finished|skipped|failed) +{PRESET} (seed\d)(.*)")

needs_ray = pytest.mark.skipif(
    importlib.util.find_spec("ray") is None or not sys.platform.startswith("linux"),
    reason=f"needs Ray ({RAY_INSTALL}) and Linux (/proc)",
)


def results_only(rows: list[dict[str, float]]) -> list[dict[str, float]]:
    """Metrics rows without the timing columns (the ones determinism does not cover)."""
    return [{k: v for k, v in row.items() if k != "wall_s" and not k.startswith("profile/")} for row in rows]


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _session_of(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat.rsplit(")", 1)[1].split()[3])  # fields after the name: state, ppid, pgrp, session


def _pids() -> list[int]:
    return [int(name) for name in os.listdir("/proc") if name.isdigit()]


@dataclass
class RayHead:
    """A Ray head node of this test module: its ``ray start --block`` process, temp dir and address."""

    process: subprocess.Popen[str]
    temp_dir: str
    address: str
    env: dict[str, str]
    output: list[str] = field(default_factory=list)

    def members(self) -> list[int]:
        """Every process of the head's session (GCS, raylet, agents, workers)."""
        return [pid for pid in _pids() if _session_of(pid) == self.process.pid]

    def worker_of(self, run_dir: Path) -> int | None:
        """The process that has ``run_dir/log.txt`` open (the Ray worker running that run)."""
        target = str(run_dir / "log.txt")
        for pid in self.members():
            try:
                links = [os.readlink(f"/proc/{pid}/fd/{fd}") for fd in os.listdir(f"/proc/{pid}/fd")]
            except OSError:
                continue
            if target in links:
                return pid
        return None

    def stop(self) -> None:
        for pid in [*self.members(), self.process.pid]:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        self.process.wait(timeout=30)
        shutil.rmtree(self.temp_dir, ignore_errors=True)


def start_head() -> RayHead:
    """``ray start --head`` on loopback: 2 CPUs, no dashboard, a small object store, own ports and token."""
    temp_dir = tempfile.mkdtemp(dir="/tmp", prefix="r")  # short: Ray's socket paths must stay < 107 chars
    env = {**os.environ, "RAY_AUTH_TOKEN": secrets.token_hex(32), "RAY_USAGE_STATS_ENABLED": "0"}
    port = _free_port()
    command = [
        sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block",
        f"--node-ip-address={HEAD_IP}", f"--port={port}", "--num-cpus=2", "--num-gpus=0",
        "--include-dashboard=false", f"--dashboard-port={_free_port()}",
        f"--dashboard-agent-listen-port={_free_port()}", f"--ray-client-server-port={_free_port()}",
        f"--temp-dir={temp_dir}", "--object-store-memory=200000000", "--disable-usage-stats",
    ]  # fmt: skip
    process = subprocess.Popen(
        command,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        preexec_fn=_default_sigint,  # its workers must see Ray's cancel as KeyboardInterrupt
    )
    head = RayHead(process, temp_dir, f"{HEAD_IP}:{port}", env)
    started = threading.Event()

    def read() -> None:
        assert process.stdout is not None
        for line in process.stdout:
            head.output.append(line)
            if "Ray runtime started" in line:
                started.set()

    threading.Thread(target=read, daemon=True).start()
    deadline = time.monotonic() + START_TIMEOUT_S
    while not started.wait(0.2):
        if process.poll() is not None or time.monotonic() > deadline:
            head.stop()
            pytest.fail("the Ray head did not start:\n" + "".join(head.output[-30:]))
    return head


@pytest.fixture(scope="module")
def ray_head() -> Iterator[RayHead]:
    head = start_head()
    try:
        yield head
    finally:
        head.stop()


@pytest.fixture(scope="module")
def local_rows(tmp_path_factory: pytest.TempPathFactory) -> dict[int, list[dict[str, float]]]:
    """The two runs by the local process pool: the rows every Ray run must reproduce."""
    out = tmp_path_factory.mktemp("local")
    results = sweep([PRESET], 2, out, scale="tiny", epochs=2, backend=LocalProcessBackend(2))
    assert [r.status for r in results] == ["finished", "finished"], [r.message for r in results]
    return {seed: results_only(read_metrics(out / PRESET / f"seed{seed}")) for seed in (0, 1)}


class Sweep:
    """``hme sweep`` in a subprocess, its stdout and stderr read line by line as they come."""

    def __init__(self, head: RayHead, out: Path, *extra: str) -> None:
        code = "from hme.cli import main; main()"
        args = [*SWEEP_ARGS, "--out", str(out), "--backend", "ray", "--address", head.address, *extra]
        self.process = subprocess.Popen(
            [sys.executable, "-c", code, *args],
            env=head.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            # Ctrl-C must reach the sweep even when this process inherited SIGINT ignored (then Python
            # would leave it ignored in the child, and the interrupt test would wait forever)
            preexec_fn=_default_sigint,
        )
        self.stdout: list[str] = []
        self.stderr: list[str] = []
        self.threads = [
            threading.Thread(target=self._read, args=(stream, lines), daemon=True)
            for stream, lines in ((self.process.stdout, self.stdout), (self.process.stderr, self.stderr))
        ]
        for thread in self.threads:
            thread.start()

    @staticmethod
    def _read(stream: object, lines: list[str]) -> None:
        for line in stream:  # type: ignore[attr-defined]
            lines.append(line.rstrip("\n"))

    def wait(self, timeout: float = 120.0) -> int:
        code = self.process.wait(timeout=timeout)
        for thread in self.threads:
            thread.join(timeout=10)
        return code

    def text(self) -> str:
        return "\n".join(["stdout:", *self.stdout, "stderr:", *self.stderr])

    def runs(self) -> dict[str, tuple[str, str]]:
        """``seed<k>`` -> (status, rest of its line) from the result lines (Ray's own notices may share a
        line: its driver prints them from another thread)."""
        found = {}
        for line in self.stdout:
            for status, seed, rest in RESULT_LINE.findall(line):
                found[seed] = (status, rest)
        return found


def _default_sigint() -> None:
    """In a child before exec: SIGINT to its default, so that the Python started there turns it into
    KeyboardInterrupt even when the test process inherited SIGINT ignored (Python keeps an ignored SIGINT
    ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def wait_for(condition: Callable[[], object], what: str, timeout: float = 120.0) -> object:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.02)
    pytest.fail(f"timed out waiting for {what}")


def freeze_after_checkpoint(pid: int, run_dir: Path) -> None:
    """Let the worker ``pid`` run in 5 ms slices until its run has a checkpoint, and leave it stopped.

    The run only advances while let go, so it is caught between its first checkpoint and its end."""
    deadline = time.monotonic() + 120.0
    os.kill(pid, signal.SIGSTOP)
    while time.monotonic() < deadline:
        status = read_status(run_dir) if (run_dir / "status.json").is_file() else None
        if status is not None:
            assert not status.get("finished"), "the run finished before it could be stopped"
            return
        os.kill(pid, signal.SIGCONT)
        time.sleep(0.005)
        os.kill(pid, signal.SIGSTOP)
    os.kill(pid, signal.SIGCONT)
    pytest.fail(f"{run_dir} wrote no checkpoint")


@needs_ray
def test_ray_sweep_through_address_equals_the_local_pool(
    ray_head: RayHead, local_rows: dict[int, list[dict[str, float]]], tmp_path: Path
) -> None:
    out = tmp_path / "ray"
    first = Sweep(ray_head, out)
    assert first.wait() == 0, first.text()
    assert {seed: status for seed, (status, _) in first.runs().items()} == {
        "seed0": "finished",
        "seed1": "finished",
    }, first.text()
    assert "runs: 2 pending, 0 running, 0 done, 0 failed" in first.stderr, first.text()
    assert "runs: 0 pending, 0 running, 2 done, 0 failed" in first.stderr, first.text()
    assert any(", 1 running," in line or ", 2 running," in line for line in first.stderr), first.text()
    for seed in (0, 1):
        assert results_only(read_metrics(out / PRESET / f"seed{seed}")) == local_rows[seed]
    # re-invoking skips the finished runs without contacting Ray
    again = Sweep(ray_head, out)
    assert again.wait() == 0, again.text()
    assert [status for status, _ in again.runs().values()] == ["skipped", "skipped"], again.text()
    assert not any(line.startswith("runs:") for line in again.stderr), again.text()


@needs_ray
def test_a_killed_worker_is_reported_and_a_rerun_resumes_its_run(
    ray_head: RayHead, local_rows: dict[int, list[dict[str, float]]], tmp_path: Path
) -> None:
    out = tmp_path / "killed"
    victim = out / PRESET / "seed0"
    first = Sweep(ray_head, out)
    pid = int(wait_for(lambda: ray_head.worker_of(victim), "the worker of seed0"))  # type: ignore[arg-type]
    freeze_after_checkpoint(pid, victim)
    os.kill(pid, signal.SIGKILL)
    assert first.wait() == 1, first.text()
    runs = first.runs()
    assert runs["seed1"][0] == "finished" and runs["seed0"][0] == "failed", first.text()
    assert f"worker pid {pid}" in runs["seed0"][1] and "WorkerCrashedError" in runs["seed0"][1], first.text()
    assert "1 of 2 runs done" in first.text()
    second = Sweep(ray_head, out)
    assert second.wait() == 0, second.text()
    runs = second.runs()
    assert runs["seed0"][0] == "finished" and runs["seed0"][1].startswith(" resumed "), second.text()
    assert runs["seed1"][0] == "skipped", second.text()
    for seed in (0, 1):
        assert results_only(read_metrics(out / PRESET / f"seed{seed}")) == local_rows[seed]


@needs_ray
def test_ctrl_c_cancels_pending_runs_and_stops_running_ones_resumably(
    ray_head: RayHead, local_rows: dict[int, list[dict[str, float]]], tmp_path: Path
) -> None:
    out = tmp_path / "interrupted"
    running = out / PRESET / "seed0"
    first = Sweep(ray_head, out, "--cpus-per-run", "2")  # one run at a time: seed1 waits
    pid = int(wait_for(lambda: ray_head.worker_of(running), "the worker of seed0"))  # type: ignore[arg-type]
    freeze_after_checkpoint(pid, running)
    wait_for(lambda: "runs: 1 pending, 1 running, 0 done, 0 failed" in first.stderr, "seed0 running")
    first.process.send_signal(signal.SIGINT)
    # Ray's driver prints its own notices from another thread, so the message may not start its line
    wait_for(lambda: any("interrupted: cancelling" in line for line in first.stderr), "the cancel")
    os.kill(pid, signal.SIGCONT)
    assert first.wait() == 130, first.text()
    assert "interrupted: cancelling 1 pending run(s), stopping 1 running" in first.text()
    assert not read_status(running)["finished"] and not (out / PRESET / "seed1" / "config.json").exists()
    assert "interrupted in epoch" in (running / "log.txt").read_text()  # the run stopped itself
    second = Sweep(ray_head, out)
    assert second.wait() == 0, second.text()
    runs = second.runs()
    assert runs["seed0"][0] == "finished" and runs["seed0"][1].startswith(" resumed "), second.text()
    assert runs["seed1"][0] == "finished", second.text()
    for seed in (0, 1):
        assert results_only(read_metrics(out / PRESET / f"seed{seed}")) == local_rows[seed]


def test_without_ray_the_backend_fails_with_the_install_command(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    result = CliRunner().invoke(app, [*SWEEP_ARGS, "--out", str(tmp_path / "s"), "--backend", "ray"])
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        f"error: --backend ray needs Ray, which is not installed: {RAY_INSTALL}"
    ]
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--address", "auto"], "error: --address apply to --backend ray only (the backend is local)"),
        (["--backend", "dask"], "error: --backend must be local or ray, got 'dask'"),
        (["--backend", "ray", "--jobs", "2"], "error: --jobs 2 sizes the local pool;"),
    ],
)
def test_backend_options_are_checked_before_anything_runs(
    args: list[str], message: str, tmp_path: Path
) -> None:
    result = CliRunner().invoke(app, [*SWEEP_ARGS, "--out", str(tmp_path / "s"), *args])
    assert result.exit_code == 2 and result.output.startswith(message), result.output
    assert not (tmp_path / "s").exists()


@needs_ray
def test_gpus_need_cuda_runs(tmp_path: Path) -> None:
    args = [*SWEEP_ARGS, "--out", str(tmp_path / "s"), "--backend", "ray", "--gpus-per-run", "0.5"]
    result = CliRunner().invoke(app, [*args, "--address", "127.0.0.1:1"])
    assert result.exit_code == 1
    expected = f"error: --gpus-per-run 0.5 needs --device cuda; {PRESET} seed0 runs on cpu"
    assert result.output.strip() == expected


def test_default_cpus_follow_the_training_loop() -> None:
    fetch = {"kind": "fetch", "trainer": {"worlds": 24, "physics_threads": None, "loop": "sequential"}}
    assert default_cpus(fetch) == 24  # the physics pool can use one thread per world
    assert default_cpus({**fetch, "trainer": {**fetch["trainer"], "physics_threads": 6}}) == 6
    assert default_cpus({**fetch, "trainer": {"worlds": 24, "physics_threads": 6, "loop": "overlapped"}}) == 7
    learners = {"worlds": 4, "physics_threads": 1, "learners": 2}
    assert default_cpus({**fetch, "trainer": {**learners, "loop": "sequential"}}) == 2  # phases alternate
    assert default_cpus({**fetch, "trainer": {**learners, "loop": "overlapped"}}) == 3
    assert default_cpus({"kind": "maze", "trainer": {}}) == 1
