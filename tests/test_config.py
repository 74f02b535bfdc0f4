"""Run configs, presets and ``--set`` overrides: typed values, and errors that name what was wrong."""

from __future__ import annotations

import pytest
from pydantic import BaseModel
from typer.testing import CliRunner

import counter_trainer
from hme.config.presets import list_presets, register_preset_family, resolve
from hme.config.run import (
    ConfigError,
    RunConfig,
    apply_overrides,
    build_config,
    config_differences,
    from_json_dict,
    parse_set_option,
    to_json_dict,
)
from hme.train.trainer import get_trainer, register_trainer


def test_resolve_applies_preset_scale_and_precedence() -> None:
    tiny = resolve("counter-bandit", "tiny")
    assert (tiny.kind, tiny.scale, tiny.epochs, tiny.checkpoint_every, tiny.seed) == (
        "counter",
        "tiny",
        4,
        2,
        0,
    )
    assert isinstance(tiny.trainer, counter_trainer.CounterConfig)
    assert tiny.trainer.arms == 4 and tiny.trainer.pulls_per_epoch == 40  # preset value, model default
    assert resolve("counter-bandit", "paper").epochs == 20
    explicit = resolve("counter-bandit", "tiny", ["epochs=9"], seed=3, epochs=7, device="cpu")
    assert (explicit.seed, explicit.epochs) == (3, 9)  # --set wins over --epochs


def test_family_preset_passes_named_groups() -> None:
    config = resolve("counter-arms-7", "tiny")
    assert config.preset == "counter-arms-7" and config.trainer.arms == 7 and config.epochs == 3
    _, families = list_presets()
    (family,) = [f for f in families if f.kind == "counter"]
    assert family.display == "counter-arms-<arms>"


def test_set_values_are_typed_by_their_field() -> None:
    config = resolve(
        "counter-bandit",
        "tiny",
        [
            "trainer.learner.epsilon=0.5",
            "trainer.arms=6",
            "trainer.hidden=[16, 4]",
            "eval_at_start=false",
            "trainer.sleep_s=1e-3",
        ],
    )
    assert config.trainer.learner.epsilon == 0.5 and config.trainer.arms == 6
    assert (
        config.trainer.hidden == (16, 4) and config.eval_at_start is False and config.trainer.sleep_s == 0.001
    )
    assert parse_set_option("a.b = c") == (("a", "b"), "c")


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        (
            "trainer.learner.epsiln=0.1",
            [
                "unknown key 'trainer.learner.epsiln'",
                "did you mean 'trainer.learner.epsilon'",
                "allowed under 'trainer.learner': epsilon, step_size",
            ],
        ),
        ("epoch=3", ["unknown key 'epoch'", "did you mean 'epochs'", "allowed at the top level"]),
        ("trainer.learner.epsilon=3", ["trainer.learner.epsilon", "less than or equal to 1"]),
        ("trainer.sleep_s=abc", ["trainer.sleep_s", "valid number"]),
        ("device=gpu", ["device", "'cpu' or 'cuda'"]),
        ("trainer.hidden=[1,x]", ["trainer.hidden", "valid tuple"]),
        ("trainer.arms.count=3", ["'trainer.arms' is a value"]),
        ("kind=maze", ["cannot change 'kind'"]),
        ("trainer=3", ["a key inside the trainer section"]),
        ("noequals", ["key.sub=value", "'noequals'"]),
    ],
)
def test_bad_overrides_name_the_key_and_what_is_allowed(override: str, expected: list[str]) -> None:
    with pytest.raises(ConfigError) as error:
        resolve("counter-bandit", "tiny", [override])
    for fragment in expected:
        assert fragment in str(error.value)


def test_unknown_preset_and_scale_list_the_known_ones() -> None:
    with pytest.raises(ConfigError) as error:
        resolve("counter-bandt", "tiny")
    message = str(error.value)
    assert "unknown preset 'counter-bandt'" in message and "did you mean 'counter-bandit'" in message
    assert "known presets: counter-bandit" in message and "family counter-arms-<arms>" in message
    with pytest.raises(ConfigError, match="unknown scale 'huge'; expected one of: paper, small, tiny"):
        resolve("counter-bandit", "huge")


def test_config_json_round_trip_and_validation_of_stored_data() -> None:
    config = resolve("counter-bandit", "tiny", ["trainer.hidden=[3]", "trainer.learner.step_size=0.25"])
    data = to_json_dict(config)
    assert from_json_dict(data) == config
    data["trainer"]["learner"]["bogus"] = 1
    data["checkpoint_every"] = -1
    with pytest.raises(ConfigError) as error:
        from_json_dict(data)
    assert "unknown key 'trainer.learner.bogus'" in str(error.value)
    assert "checkpoint_every: Input should be greater than or equal to 0" in str(error.value)
    with pytest.raises(ConfigError, match="epochs: Field required"):
        build_config({"preset": "x", "kind": "counter", "trainer": {}})


def test_unknown_kind_and_bad_registrations_fail_clearly() -> None:
    with pytest.raises(ConfigError, match=r"unknown trainer kind 'countr'.*did you mean 'counter'"):
        build_config({"preset": "x", "kind": "countr", "epochs": 1, "trainer": {}})

    class Loose(BaseModel):
        value: int = 0

    with pytest.raises(ValueError, match="extra='forbid'"):
        register_trainer("loose", Loose, counter_trainer.CounterTrainer)
    with pytest.raises(ValueError, match="does not match the preset family pattern"):
        register_preset_family(r"x-(?P<n>\d+)", "counter", counter_trainer.counter_arms, "bad", example="x-y")
    assert get_trainer("counter").config_model is counter_trainer.CounterConfig


def test_config_differences_ignore_only_the_budget() -> None:
    base = resolve("counter-bandit", "tiny")
    assert config_differences(base, resolve("counter-bandit", "tiny", epochs=12)) == []
    changed = resolve("counter-bandit", "tiny", ["trainer.learner.epsilon=0.3"], seed=1)
    assert config_differences(base, changed) == ["seed: 0 -> 1", "trainer.learner.epsilon: 0.2 -> 0.3"]
    data = apply_overrides(to_json_dict(base), ["trainer.arms=9"], "counter")
    assert RunConfig.model_validate(data).trainer.arms == 9


def test_presets_command_lists_presets_and_families() -> None:
    import hme.cli.train_commands  # noqa: F401  (registers the commands)
    from hme.cli.app import app

    result = CliRunner().invoke(app, ["presets"])
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert any(line.startswith("counter-bandit ") and "Test bandit trainer." in line for line in lines)
    assert any(line.startswith("counter-arms-<arms> ") and "(e.g. counter-arms-3)" in line for line in lines)


def test_null_clears_an_optional_text_field_instead_of_becoming_text() -> None:
    assert resolve("counter-bandit", "tiny", ["init_from=/some/run"]).init_from == "/some/run"
    assert resolve("counter-bandit", "tiny", ["init_from=null"]).init_from is None
    with pytest.raises(ConfigError, match=r"trainer\.arms"):
        resolve("counter-bandit", "tiny", ["trainer.arms=null"])  # not optional: still refused
