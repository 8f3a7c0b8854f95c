"""The PX4 preflight comparison (the vehicle side is in tests/integration/test_safety.py)."""

from __future__ import annotations

import asyncio

import pytest

from companion.params import ConfigError
from companion.runtime.preflight import CHECKED, PreflightParams, run_preflight
from companion.runtime.px4_param_file import ParamFile

FILE = ParamFile.load(PreflightParams().resolve_param_file())


def vehicle(**changes: float | None):
    values = {name: FILE.value(name) for name in CHECKED}
    values.update(changes)

    async def read(name: str, integer: bool) -> int | float:
        value = values.get(name)
        if value is None:
            raise RuntimeError("DOES_NOT_EXIST")
        return int(value) if integer else float(value)

    return read


def check(params: PreflightParams, **changes: float | None):
    return asyncio.run(run_preflight(params, vehicle(**changes)))


def test_the_shipped_parameters_pass():
    report = check(PreflightParams())
    assert report.ok and set(report.values) == set(CHECKED)
    assert report.summary().startswith("preflight OK (10 parameters match")


def test_differences_beyond_the_tolerance_fail_with_the_values():
    p = PreflightParams()
    assert check(p, UUV_ROLL_P=4.0 * 1.009).ok  # within 1 %
    report = check(p, UUV_THRUST_SAT=0.1, UUV_ROLL_P=4.0 * 1.02, COM_OBL_RC_ACT=6)
    assert not report.ok
    assert [o.name for o in report.offending] == ["UUV_THRUST_SAT", "COM_OBL_RC_ACT", "UUV_ROLL_P"]
    text = report.summary()
    assert "UUV_THRUST_SAT: vehicle 0.1, expected 1.0 (differs)" in text
    assert "COM_OBL_RC_ACT: vehicle 6, expected 5 (differs)" in text
    assert check(PreflightParams(rel_tolerance=0.05), UUV_ROLL_P=4.0 * 1.02).ok


def test_missing_on_the_vehicle_or_in_the_file_fails():
    report = check(PreflightParams(), UUV_YAW_D=None)
    assert [o.name for o in report.offending] == ["UUV_YAW_D"]
    assert "cannot read: DOES_NOT_EXIST" in report.summary()
    report = check(PreflightParams(names=("UUV_THRUST_SAT", "NO_SUCH_PARAM")))
    assert [o.problem for o in report.offending] == ["not in hippocampus.params"]


def test_params_validation_and_file_lookup(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        PreflightParams(param_file=str(tmp_path / "none.params")).resolve_param_file()
    with pytest.raises(ConfigError, match=r"preflight\.names"):
        PreflightParams.from_mapping({"names": []})
    with pytest.raises(ConfigError, match=r"preflight\.rel_tolerance"):
        PreflightParams.from_mapping({"rel_tolerance": -1.0})
    bad = tmp_path / "bad.params"
    bad.write_text("1\t1\tUUV_THRUST_SAT\n")
    with pytest.raises(ConfigError, match=r"preflight\.param_file"):
        check(PreflightParams(param_file=str(bad)))
