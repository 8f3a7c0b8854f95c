"""The composed companion configuration: every section, cross-checks, clear errors."""

from __future__ import annotations

import dataclasses
import tomllib

import pytest

from companion.params import ConfigError
from companion.runtime.config import CompanionConfig, load_config


def test_defaults_are_valid_and_every_section_is_a_table(tmp_path):
    config = CompanionConfig()
    names = [f.name for f in dataclasses.fields(CompanionConfig)]
    assert names == [
        "vehicle",
        "environment",
        "ring",
        "feasibility",
        "sampling",
        "planner",
        "detours",
        "controller",
        "ring_estimator",
        "detections",
        "camera",
        "link",
        "mission",
        "braking",
        "service",
        "preflight",
        "watchdog",
    ]
    path = tmp_path / "c.toml"
    path.write_text(config.to_toml())
    assert load_config(path) == config
    assert load_config(None) == config


def test_sections_load_from_one_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(
        "[feasibility]\nomega_max = 2.0\n\n[sampling]\nhorizon_count = 4\n\n"
        "[link]\nurl = 'udpin://127.0.0.1:14541'\n\n[mission]\nrate = 25.0\n\n"
        "[[environment.spheres]]\ncenter = [1.0, 2.0, 0.5]\nradius = 0.1\n"
    )
    config = load_config(path)
    assert config.feasibility.omega_max == 2.0 and config.sampling.horizon_count == 4
    assert config.link.url.endswith(":14541") and config.mission.rate == 25.0
    assert config.environment.spheres[0].radius == 0.1
    assert config.feasibility.resolve(config.vehicle).f_max == pytest.approx(
        0.8 * config.vehicle.max_total_thrust
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[mission]\nstart_thrust = 0.1\n", r"mission\.start_thrust .* must exceed"),
        ("[mission]\nidle_thrust = 2.0\n", r"unknown key 'mission\.idle_thrust'"),
        ("[braking]\nmax_thrust = 60.0\n", r"braking\.max_thrust .* exceeds"),
        ("[feasibility]\nomega_max = -1.0\n", r"feasibility\.omega_max"),
        (
            "[sampling]\nhorizon_cout = 3\n",
            r"unknown key 'sampling\.horizon_cout' \(did you mean 'horizon_count'\?\)",
        ),
        ("[link]\nurl = 'udp://:14540'\n", "deprecated"),
        ("[detections]\nhost = 'localhost'\n", "IP address literal"),
        ("[ring_estimator]\nmotion_model = 'spiral'\n", r"ring_estimator\.motion_model"),
        ("[missions]\nrate = 1.0\n", r"unknown key 'missions' \(did you mean 'mission'\?\)"),
    ],
)
def test_typos_and_bad_values_name_the_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_config(path)


def test_strings_that_need_quoting_survive_the_toml_round_trip(tmp_path):
    # quotes, backslashes, a newline, a tab and non-ASCII: tomli-w escapes what TOML needs
    awkward = 'C:\\runs\\"quoted" dir\nwith\ttab ü'
    config = dataclasses.replace(
        CompanionConfig(),
        service=dataclasses.replace(CompanionConfig().service, run_directory=awkward),
    )
    path = tmp_path / "c.toml"
    path.write_text(config.to_toml(), encoding="utf-8")
    loaded = load_config(path)
    assert loaded.service.run_directory == awkward
    assert loaded == config


def test_derived_keys_are_left_out_and_load_back_as_none():
    # None (derived from the vehicle) has no TOML spelling: the key is absent from the dump
    config = CompanionConfig()
    none_keys = [k for k, v in config.to_mapping()["feasibility"].items() if v is None]
    assert none_keys, "the default feasibility limits are derived from the vehicle"
    dumped = tomllib.loads(config.to_toml())["feasibility"]
    assert not set(none_keys) & set(dumped)
