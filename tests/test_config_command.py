"""``hme config``: the resolved config as ``hme train`` writes it, and the list of valid keys."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

import counter_trainer  # noqa: F401  (registers the counter-bandit preset)
import hme.cli.config_command  # registers the command (hme.cli.app is then bound too)
import hme.cli.train_commands  # noqa: F401  (registers hme train)
from hme.cli.app import app
from hme.config.presets import resolve
from hme.config.run import config_keys, flatten, to_json_dict

SETS = ["--set", "trainer.arms=3", "--set", "trainer.learner.epsilon=0.5"]


def test_config_prints_what_train_writes_to_config_json(tmp_path: Path) -> None:
    cli = CliRunner()
    shown = cli.invoke(app, ["config", "counter-bandit", "--scale", "tiny", "--epochs", "1", *SETS])
    assert shown.exit_code == 0, shown.output
    out = tmp_path / "run"
    args = ["--preset", "counter-bandit", "--scale", "tiny", "--epochs", "1", "--out", str(out), *SETS]
    trained = cli.invoke(app, ["train", *args, "--no-progress"])
    assert trained.exit_code == 0, trained.output
    assert shown.stdout == (out / "config.json").read_text()
    assert json.loads(shown.stdout)["trainer"]["learner"]["epsilon"] == 0.5


def test_keys_list_value_type_default_and_help() -> None:
    result = CliRunner().invoke(app, ["config", "counter-bandit", "--scale", "tiny", "--keys", *SETS])
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0].startswith("# 22 keys of preset counter-bandit (kind counter, scale tiny)")
    at = lines.index("trainer.learner.epsilon = 0.5  [float >= 0.0 <= 1.0; default 0.2]")
    assert lines[at + 1] == "    Exploration probability."
    assert "trainer.hidden = [8, 8]  [tuple[int, ...]; default [8, 8]]" in lines
    assert "scale = \"tiny\"  ['paper' | 'small' | 'tiny'; default \"paper\"; chosen with --scale]" in lines
    assert "epochs = 4  [int >= 0; no default]" in lines
    keys = [line.split(" = ")[0] for line in lines[1:] if not line.startswith("    ")]
    assert len(keys) == 22 and "trainer.learner.step_size" in keys


@pytest.mark.parametrize(
    ("preset", "own", "foreign"),
    [
        ("counter-bandit", "trainer.arms", "trainer.n_blocks"),
        ("individual", "trainer.n_blocks", "trainer.arms"),
    ],
)
def test_the_trainer_keys_follow_the_kind_and_each_is_accepted_by_set(
    preset: str, own: str, foreign: str
) -> None:
    config = resolve(preset, "tiny")
    listed = {key.key: key for key in config_keys(config.kind)}
    assert own in listed and foreign not in listed
    assert set(listed) == set(flatten(to_json_dict(config)))  # every key of config.json, nothing else
    for key, value in flatten(to_json_dict(config)).items():
        if key in ("preset", "scale", "kind") or value is None:  # a str-or-null key reads `null` as text
            continue
        raw = value if isinstance(value, str) else json.dumps(value)
        assert flatten(to_json_dict(resolve(preset, "tiny", [f"{key}={raw}"])))[key] == value, key


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (
            ["counter-bandit", "--set", "trainer.learner.epsiln=0.1"],
            "error: --set: unknown key 'trainer.learner.epsiln'; did you mean 'trainer.learner.epsilon'?",
        ),
        (["counter-bandt", "--keys"], "error: unknown preset 'counter-bandt'"),
        (
            ["counter-bandit", "--scale", "huge"],
            "error: unknown scale 'huge'; expected one of: paper, small, tiny",
        ),
        (
            ["counter-bandit", "--set", "trainer.arms=1"],
            "trainer.arms: Input should be greater than or equal to 2",
        ),
    ],
)
def test_a_bad_key_preset_or_value_exits_2_with_the_message(
    args: list[str], expected: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["config", *args])
    assert result.exit_code == 2, result.output
    assert expected in result.output and "Traceback" not in result.output
    assert result.stdout == "" and list(tmp_path.iterdir()) == []
