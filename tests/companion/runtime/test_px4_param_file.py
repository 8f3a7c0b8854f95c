"""QGroundControl .params files: parsing, typed values, errors with line numbers, writing."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.runtime.px4_param_file import (
    Comment,
    MavParamType,
    ParamFile,
    ParamFileError,
    Px4Param,
)

REPO_FILE = Path(__file__).resolve().parents[3] / "px4_params" / "hippocampus.params"

SAMPLE = """\
# Onboard parameters for Vehicle 1
#
# Vehicle-Id\tComponent-Id\tName\tValue\tType
1\t1\tUUV_ROLL_P\t4.000000000000000000\t9
1\t1\tCA_ROTOR_COUNT\t4\t6
1\t1\tFUTURE_PARAM\t-2.5\t9

1\t1\tMAV_0_RATE\t1200\t6
"""


def test_parse_typed_values_and_unknown_names_kept() -> None:
    pf = ParamFile.parse(SAMPLE, "sample.params")
    assert pf.names() == ["UUV_ROLL_P", "CA_ROTOR_COUNT", "FUTURE_PARAM", "MAV_0_RATE"]
    roll = pf.get("UUV_ROLL_P")
    assert roll is not None and roll.type is MavParamType.REAL32
    assert isinstance(roll.value, float) and roll.value == 4.0
    count = pf.get("CA_ROTOR_COUNT")
    assert count is not None and count.type is MavParamType.INT32
    assert isinstance(count.value, int) and count.value == 4
    assert pf.value("FUTURE_PARAM") == -2.5
    assert "FUTURE_PARAM" in pf and "NOPE" not in pf
    assert len(pf) == 4
    assert pf.value("NOPE", 7) == 7
    with pytest.raises(KeyError, match="NOPE"):
        pf.value("NOPE")


def test_round_trip_keeps_comments_and_values() -> None:
    pf = ParamFile.parse(SAMPLE)
    again = ParamFile.parse(pf.dumps())
    assert again.as_dict() == pf.as_dict()
    assert [e for e in again.entries if isinstance(e, Comment)] == [
        e for e in pf.entries if isinstance(e, Comment)
    ]
    assert pf.dumps().count("\t") == 4 * 4 + 4  # params tab separated; header comment keeps its


def test_space_separated_lines_are_accepted() -> None:
    pf = ParamFile.parse("1 1 UUV_YAW_P 3.5 9\n")
    assert pf.value("UUV_YAW_P") == 3.5


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("1\t1\tUUV_ROLL_P\t4.0", "expected 5 fields"),
        ("1\t1\tUUV_ROLL_P\t4.0\t9\textra", "expected 5 fields"),
        ("x\t1\tUUV_ROLL_P\t4.0\t9", "must be integers"),
        ("1\t1\tUUV_ROLL_P\tfour\t9", "bad value"),
        ("1\t1\tUUV_ROLL_P\tnan\t9", "finite"),
        ("1\t1\tUUV_ROLL_P\t4.0\t42", "unknown MAV_PARAM_TYPE"),
        ("1\t1\tCA_ROTOR_COUNT\t4.5\t6", "integer"),
        ("1\t1\tCA_ROTOR_COUNT\t4294967296\t6", "out of range"),
        ("1\t1\tSOME_VERY_LONG_PARAM_NAME\t1\t6", "longer than 16"),
        ("1\t300\tUUV_ROLL_P\t4.0\t9", "component_id"),
    ],
)
def test_malformed_line_is_an_error_with_line_number(line: str, message: str) -> None:
    text = f"# header\n1\t1\tGOOD\t1\t6\n{line}\n"
    with pytest.raises(ParamFileError, match=message) as info:
        ParamFile.parse(text, "bad.params")
    assert "bad.params:3" in str(info.value)


def test_duplicate_names_name_both_lines() -> None:
    with pytest.raises(
        ParamFileError, match=r"x\.params:3: duplicate parameter A \(first on line 1\)"
    ):
        ParamFile.parse("1\t1\tA\t1\t6\n\n1\t1\tA\t2\t6\n", "x.params")


def test_integer_value_written_as_float_is_accepted_for_int_types() -> None:
    pf = ParamFile.parse("1\t1\tCOM_OBL_RC_ACT\t5.0\t6\n")
    assert pf.value("COM_OBL_RC_ACT") == 5 and isinstance(pf.value("COM_OBL_RC_ACT"), int)


def test_integer_ranges_per_type() -> None:
    assert MavParamType.UINT8.integer_range == (0, 255)
    assert MavParamType.INT8.integer_range == (-128, 127)
    assert MavParamType.INT32.integer_range == (-(2**31), 2**31 - 1)
    with pytest.raises(ValueError):
        _ = MavParamType.REAL32.integer_range
    with pytest.raises(ParamFileError, match="out of range"):
        Px4Param("X", -1, MavParamType.UINT8)


def test_set_and_append_group() -> None:
    pf = ParamFile.parse(SAMPLE)
    changed = pf.set("UUV_ROLL_P", 5)  # keeps REAL32 type
    assert changed.type is MavParamType.REAL32 and pf.value("UUV_ROLL_P") == 5.0
    pf.set("NEW_INT", 3)
    pf.set("NEW_FLOAT", 0.25)
    new_int, new_float = pf.get("NEW_INT"), pf.get("NEW_FLOAT")
    assert new_int is not None and new_int.type is MavParamType.INT32
    assert new_float is not None and new_float.type is MavParamType.REAL32
    pf.append_group(
        "Offboard loss handling\nsecond line",
        [Px4Param("COM_OF_LOSS_T", 1.0), Px4Param("COM_OBL_RC_ACT", 5, MavParamType.INT32)],
    )
    text = pf.dumps()
    assert "\n\n# Offboard loss handling\n# second line\n1\t1\tCOM_OF_LOSS_T\t1.0\t9\n" in text
    assert ParamFile.parse(text).value("COM_OBL_RC_ACT") == 5
    with pytest.raises(ParamFileError, match="already set"):
        pf.append_group("again", [Px4Param("COM_OF_LOSS_T", 2.0)])
    with pytest.raises(ParamFileError, match="integer"):
        pf.set("CA_ROTOR_COUNT", 2.5)


def test_save_and_load(tmp_path: Path) -> None:
    pf = ParamFile.parse(SAMPLE)
    path = tmp_path / "out.params"
    pf.save(path)
    assert ParamFile.load(path).as_dict() == pf.as_dict()
    with pytest.raises(ParamFileError, match="not found"):
        ParamFile.load(tmp_path / "missing.params")


def test_repository_file_has_the_uuv_attitude_group() -> None:
    pf = ParamFile.load(REPO_FILE)
    values = pf.as_dict()
    # docs/design.md §8 gains
    assert values["UUV_ROLL_P"] == 4.0 and values["UUV_ROLL_D"] == 1.5
    # pitch and yaw P doubled from PX4's 4.0: P/D = 4 rad/s covers the planner's 3 rad/s
    assert values["UUV_PITCH_P"] == 8.0 and values["UUV_PITCH_D"] == 2.0
    assert values["UUV_YAW_P"] == 8.0 and values["UUV_YAW_D"] == 2.0
    assert 0.0 < values["UUV_TORQUE_SAT"] <= 1.0
    assert 0.0 < values["UUV_THRUST_SAT"] <= 1.0
    comments = [e.text for e in pf.entries if isinstance(e, Comment) and e.text]
    assert any("uuv_att_control" in c for c in comments)
