"""Vehicle parameters: hippo3 defaults, derived planning quantities, validated loading."""

from __future__ import annotations

import math

import pytest

from companion.model.vehicle import DUECKER_HIPPOCAMPUS, HIPPO3, VehicleParams
from companion.params import ConfigError
from companion.runtime.config import CompanionConfig


def test_hippo3_values_of_the_design_reference():
    v = HIPPO3
    assert v.mass == 2.31
    assert v.inertia == (0.0024, 0.010717, 0.010717)
    assert v.added_mass == (1.11, 2.8, 2.8)
    assert v.added_inertia == (0.00451, 0.0163, 0.0163)
    assert v.linear_damping == (5.39, 17.36, 17.36)
    assert v.angular_damping == (0.00174, 0.007, 0.007)
    assert v.thruster_count == 4
    for pos in v.thruster_positions:
        assert pos[0] == 0.0 and abs(pos[1]) == 0.0686 and abs(pos[2]) == 0.0686
    # the four thrusters sit at the four distinct (±y, ±z) corners
    assert (
        len({(math.copysign(1, p[1]), math.copysign(1, p[2])) for p in v.thruster_positions}) == 4
    )
    assert sum(v.thruster_spin) == 0.0  # reaction torques cancel at equal thrust


def test_planning_model_is_derived_not_typed_twice():
    assert HIPPO3.planning_mass == pytest.approx(2.31 + 1.11)
    assert HIPPO3.planning_damping == 5.39
    heavier = HIPPO3.replace(mass=3.0, added_mass=(2.0, 2.8, 2.8))
    assert heavier.planning_mass == pytest.approx(5.0)
    # derived quantities are not configuration keys
    with pytest.raises(ConfigError, match=r"unknown key 'vehicle\.planning_mass'"):
        VehicleParams.from_mapping({"planning_mass": 3.42})


def test_thrust_curve_derived_limits():
    # 3.313e-3·50² + 0.1086·50 − 0.8576 ≈ 12.855 N per thruster at 50 rev/s
    assert HIPPO3.max_thrust_per_thruster == pytest.approx(12.8549, abs=1e-3)
    assert HIPPO3.max_total_thrust == pytest.approx(4 * 12.8549, abs=4e-3)
    c2, c1, c0 = HIPPO3.thrust_coefficients
    n0 = HIPPO3.deadband_speed
    # docs/design.md says "dead band below ~7.3 rev/s"; the curve's own root is 6.58 rev/s
    assert 6.5 < n0 < 7.4
    assert c2 * n0**2 + c1 * n0 + c0 == pytest.approx(0.0, abs=1e-12)


def test_from_toml_file(tmp_path):
    path = tmp_path / "vehicle.toml"
    path.write_text("[vehicle]\nmass = 1.47\nlinear_damping = [4.0, 10.0, 10.0]\n")
    v = VehicleParams.from_toml(path)
    assert v.mass == 1.47 and v.linear_damping == (4.0, 10.0, 10.0)
    assert v.inertia == HIPPO3.inertia  # untouched keys keep the hippo3 default
    flat = tmp_path / "flat.toml"
    flat.write_text("mass = 2.0\n")
    assert VehicleParams.from_toml(flat).mass == 2.0


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"mass": -1.0}, r"vehicle\.mass must be finite and > 0"),
        ({"mass": 0}, r"vehicle\.mass"),
        ({"mass": float("nan")}, r"vehicle\.mass must be finite"),
        ({"mass": "heavy"}, r"vehicle\.mass must be a number"),
        ({"mas": 2.0}, r"unknown key 'vehicle\.mas' \(did you mean 'mass'\?\)"),
        ({"inertia": [1.0, 2.0]}, r"vehicle\.inertia must have 3 elements"),
        ({"inertia": [1.0, -2.0, 1.0]}, r"vehicle\.inertia"),
        (
            {"linear_damping": [1.0, float("inf"), 1.0]},
            r"vehicle\.linear_damping\[1\] must be finite",
        ),
        ({"thruster_spin": [1.0, 1.0, 0.5, -1.0]}, r"vehicle\.thruster_spin\[2\]"),
        ({"thrust_coefficients": [-1.0, 0.1, 0.0]}, r"vehicle\.thrust_coefficients\[0\]"),
        ({"reverse_thrust_ratio": 1.5}, r"vehicle\.reverse_thrust_ratio must be <= 1"),
        ({"max_motor_speed": 1.0}, r"no positive thrust at max_motor_speed"),
        ({"tip_length": True}, r"vehicle\.tip_length must be a number"),
    ],
)
def test_bad_values_are_clear_errors_naming_the_key(table, message):
    with pytest.raises(ConfigError, match=message):
        VehicleParams.from_mapping(table)


def test_nan_in_a_toml_file_is_rejected(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[vehicle]\nmass = nan\n")
    with pytest.raises(ConfigError, match=r"vehicle\.mass must be finite"):
        VehicleParams.from_toml(path)
    broken = tmp_path / "broken.toml"
    broken.write_text("[vehicle\nmass = 1\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        VehicleParams.from_toml(broken)
    with pytest.raises(ConfigError, match="not found"):
        VehicleParams.from_toml(tmp_path / "missing.toml")


def test_companion_config_composes_sections_and_rejects_typos(tmp_path):
    path = tmp_path / "companion.toml"
    path.write_text("[vehicle]\nmass = 2.5\n")
    cfg = CompanionConfig.from_toml(path)
    assert cfg.vehicle.mass == 2.5
    assert cfg.to_mapping()["vehicle"]["inertia"] == list(HIPPO3.inertia)
    path.write_text("[vehicel]\nmass = 2.5\n")
    with pytest.raises(ConfigError, match=r"unknown key 'vehicel' \(did you mean 'vehicle'\?\)"):
        CompanionConfig.from_toml(path)


def test_mismatch_vehicle_differs_only_where_the_design_says():
    assert DUECKER_HIPPOCAMPUS.mass == 1.47
    assert abs(DUECKER_HIPPOCAMPUS.thruster_positions[0][1]) == 0.055
    assert DUECKER_HIPPOCAMPUS.planning_mass != HIPPO3.planning_mass
