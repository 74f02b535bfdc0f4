"""Every ``config.json`` committed with the recorded runs still loads with this version of the code
(old spellings through their documented aliases), and loads to the same config it stores."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from hme.config.run import from_json_dict, to_json_dict
from hme.train.run_dir import read_config_json

ROOT = Path(__file__).resolve().parents[1]


def committed_configs() -> list[Path]:
    """The run configs among the committed ``config.json`` files (a benchmark that is not an ``hme`` run,
    such as the SB3 reference, stores its arguments under that name too, without a ``kind``)."""
    listed = subprocess.run(
        ["git", "ls-files", "*config.json"], cwd=ROOT, capture_output=True, text=True, check=False
    ).stdout.split()
    paths = (
        [ROOT / name for name in listed if name.endswith("/config.json")]
        if listed
        else sorted((ROOT / "benchmarks" / "results").rglob("config.json"))  # a source tree without git
    )
    return [path for path in paths if "kind" in json.loads(path.read_text(encoding="utf-8"))]


CONFIGS = committed_configs()


def test_the_recorded_runs_have_configs() -> None:
    assert len(CONFIGS) >= 20


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: str(p.relative_to(ROOT).parent))
def test_committed_config_loads(path: Path) -> None:
    config = from_json_dict(read_config_json(path.parent))
    again = from_json_dict(json.loads(json.dumps(to_json_dict(config))))
    assert again == config
