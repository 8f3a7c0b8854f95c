"""Parameter table, bytewise PARAM encoding, and the shipped px4_params file's consistency."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.model.vehicle import VehicleParams
from companion.runtime.px4_param_file import ParamFile
from sitl.px4.param_table import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    ParamEntry,
    ParamTable,
    decode_bytewise,
    encode_bytewise,
    float32,
    is_signalling_nan_pattern,
    load_param_table,
)
from sitl.simulation.runner import DEFAULT_PARAM_FILE


@settings(max_examples=200, deadline=None)
@given(st.integers(min_value=-(2**31), max_value=2**31 - 1))
def test_int32_bytewise_round_trip(value):
    if is_signalling_nan_pattern(value):
        with pytest.raises(ValueError, match="signalling NaN"):
            ParamEntry("X", value, MAV_PARAM_TYPE_INT32)
        return
    assert ParamEntry("X", value, MAV_PARAM_TYPE_INT32).value == value
    wire = encode_bytewise(value, MAV_PARAM_TYPE_INT32)
    assert struct.pack("<f", wire) == struct.pack("<i", value)
    assert decode_bytewise(wire, MAV_PARAM_TYPE_INT32) == value


def test_signalling_nan_patterns_are_refused():
    for value in (-4194305, -8388607, 2139095041, 2143289343):
        assert is_signalling_nan_pattern(value)
        with pytest.raises(ValueError, match="signalling NaN"):
            ParamEntry("X", value, MAV_PARAM_TYPE_INT32)
    for value in (-4194304, -8388608, 2139095040, 2143289344, 0, -1, 60001):
        assert not is_signalling_nan_pattern(value)


@settings(max_examples=200, deadline=None)
@given(st.floats(width=32, allow_nan=False, allow_infinity=False))
def test_real32_round_trip(value):
    assert decode_bytewise(encode_bytewise(value, MAV_PARAM_TYPE_REAL32), 9) == value


def test_entries_validate_names_types_and_ranges():
    assert ParamEntry("UUV_ROLL_P", 0.1, 9).value == float32(0.1)
    assert ParamEntry("X", 3.0, 6).value == 3 and isinstance(ParamEntry("X", 3.0, 6).value, int)
    for bad in (
        lambda: ParamEntry("", 1, 6),
        lambda: ParamEntry("A_NAME_LONGER_THAN_16", 1, 6),
        lambda: ParamEntry("X", 1.5, 6),
        lambda: ParamEntry("X", 2**31, 6),
        lambda: ParamEntry("X", math.nan, 9),
        lambda: ParamEntry("X", 1, 10),  # REAL64 cannot travel in PARAM_VALUE
        lambda: ParamEntry("X", True, 6),
    ):
        with pytest.raises(ValueError):
            bad()


def test_table_lookup_and_updates_keep_the_type():
    table = ParamTable([ParamEntry("A", 1, 6), ParamEntry("B", 0.5, 9)])
    assert len(table) == 2 and table.index_of("B") == 1 and table.by_index(0).name == "A"
    assert "A" in table and "C" not in table
    assert table.value("C", 7.0) == 7.0
    with pytest.raises(KeyError):
        table.value("C")
    with pytest.raises(IndexError):
        table.by_index(2)
    assert table.set_from_wire("A", encode_bytewise(42, 6)).value == 42
    assert table.set_from_wire("B", 0.25).value == 0.25
    with pytest.raises(ValueError):
        table.set("A", 0.5)
    with pytest.raises(ValueError, match="twice"):
        ParamTable([ParamEntry("A", 1, 6), ParamEntry("A", 2, 6)])


def test_shipped_file_loads_and_agrees_with_the_vehicle_model():
    table = load_param_table(DEFAULT_PARAM_FILE)
    assert len(table) == len(ParamFile.load(DEFAULT_PARAM_FILE))
    assert table.value("SYS_AUTOSTART") == 60001
    assert table.value("MAV_TYPE") == 12  # submarine
    assert (table.value("MAV_SYS_ID"), table.value("MAV_COMP_ID")) == (1, 1)
    assert table.value("COM_OBL_RC_ACT") in range(8)
    assert 0.0 < table.value("COM_OF_LOSS_T") <= 1.0
    # control allocation: the same geometry as companion.model.vehicle (one vehicle, two files)
    v = VehicleParams()
    assert table.value("CA_ROTOR_COUNT") == len(v.thruster_positions) == 4
    assert int(table.value("CA_R_REV")) == 0b1111  # all reversible
    for i, (pos, spin) in enumerate(zip(v.thruster_positions, v.thruster_spin)):
        for axis, value in zip("XYZ", pos):
            assert table.value(f"CA_ROTOR{i}_P{axis}") == pytest.approx(value)
        assert [table.value(f"CA_ROTOR{i}_A{a}") for a in "XYZ"] == [1.0, 0.0, 0.0]
        km = table.value(f"CA_ROTOR{i}_KM")
        assert km == pytest.approx(spin * v.reaction_torque_coefficient)


def test_every_group_of_the_shipped_file_has_a_comment():
    lines = DEFAULT_PARAM_FILE.read_text().splitlines()
    groups: list[list[str]] = [[]]
    for line in lines:
        if not line.strip():
            groups.append([])
        else:
            groups[-1].append(line)
    for group in groups:
        if any(not line.startswith("#") for line in group):
            assert group[0].startswith("#"), f"group without a comment: {group[:2]}"
