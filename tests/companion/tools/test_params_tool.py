"""``hippo params apply|check`` through real MAVSDK against the SITL stand-in."""

from __future__ import annotations

import json

import pytest

from companion.runtime.px4_param_file import MavParamType, ParamFile, Px4Param
from companion.tools.cli import main
from companion.tools.params_tool import values_match
from sitl.simulation.runner import DEFAULT_PARAM_FILE, create_stand_in
from tests.ports import free_udp_port

pytestmark = pytest.mark.integration


@pytest.fixture
def vehicle():
    """A running stand-in streaming to a free port; yields (stand_in, the URL to listen on)."""
    port = free_udp_port()
    stand_in = create_stand_in("static", f"udpout://127.0.0.1:{port}")
    stand_in.start()
    try:
        yield stand_in, f"udpin://127.0.0.1:{port}"
    finally:
        stand_in.stop()


def _edited(tmp_path, changes: dict[str, float | int], extra=()) -> str:
    pf = ParamFile.load(DEFAULT_PARAM_FILE)
    for name, value in changes.items():
        pf.set(name, value)
    for p in extra:
        pf.entries.append(p)
    path = tmp_path / "edited.params"
    pf.save(path)
    return str(path)


def test_values_match_at_float32_precision():
    p = Px4Param("UUV_ROLL_P", 0.1)
    assert values_match(p, 0.10000000149011612)  # 0.1 as float32
    assert not values_match(p, 0.1001)
    assert values_match(Px4Param("SYS_AUTOSTART", 60001, MavParamType.INT32), 60001)
    assert not values_match(Px4Param("SYS_AUTOSTART", 60001, MavParamType.INT32), 60002)


def test_check_the_shipped_file_against_the_stand_in(vehicle, capsys):
    _, url = vehicle
    code = main(["params", "check", str(DEFAULT_PARAM_FILE), "--connect", url, "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0, report
    assert report["ok"] and report["checked"] == len(ParamFile.load(DEFAULT_PARAM_FILE))
    assert report["mismatched"] == [] and report["missing"] == [] and report["changed"] == []


def test_apply_sets_what_differs_and_verifies(vehicle, tmp_path, capsys):
    stand_in, url = vehicle
    path = _edited(tmp_path, {"UUV_PITCH_P": 5.25, "COM_OBL_RC_ACT": 7, "COM_OF_LOSS_T": 0.8})
    assert main(["params", "check", path, "--connect", url]) == 1
    out = capsys.readouterr().out
    assert "differs   UUV_PITCH_P: vehicle 8.0, file 5.25" in out and "FAILED" in out

    assert main(["params", "apply", path, "--connect", url, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert sorted(report["changed"]) == ["COM_OBL_RC_ACT", "COM_OF_LOSS_T", "UUV_PITCH_P"]
    table = stand_in.vehicle.params
    assert table.value("UUV_PITCH_P") == pytest.approx(5.25)
    assert table.value("COM_OBL_RC_ACT") == 7
    assert stand_in.simulation.gains.pitch_p == pytest.approx(5.25)  # live in the controller
    # applying again changes nothing; check now agrees
    assert main(["params", "apply", path, "--connect", url, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["changed"] == []
    assert main(["params", "check", path, "--connect", url]) == 0


def test_unknown_names_wrong_types_and_refused_values_are_reported(vehicle, tmp_path, capsys):
    stand_in, url = vehicle
    extra = [
        Px4Param("NOT_A_PARAM", 1.0),
        Px4Param("MAV_SYS_ID", 1.0, MavParamType.REAL32),  # INT32 on the vehicle
    ]
    pf = ParamFile.load(DEFAULT_PARAM_FILE)
    pf.entries = [e for e in pf.entries if getattr(e, "name", None) != "MAV_SYS_ID"]
    pf.entries.extend(extra)
    pf.set("UUV_ROLL_P", -1.0)  # the stand-in refuses negative gains
    path = tmp_path / "bad.params"
    pf.save(path)
    assert main(["params", "apply", str(path), "--connect", url, "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["missing"] == ["NOT_A_PARAM"]
    assert report["type_errors"] == ["MAV_SYS_ID"]
    [refused] = report["mismatched"]
    assert refused["name"] == "UUV_ROLL_P" and refused["actual"] == pytest.approx(4.0)
    assert refused["error"]  # MAVSDK's ParamResult name
    assert stand_in.vehicle.params.value("UUV_ROLL_P") == pytest.approx(4.0)


def test_no_vehicle_is_a_clear_error(tmp_path, capsys):
    url = f"udpin://127.0.0.1:{free_udp_port()}"
    code = main(["params", "check", str(DEFAULT_PARAM_FILE), "--connect", url, "--timeout", "0.3"])
    assert code == 1  # a link failure, as for hippo run
    assert "no autopilot" in capsys.readouterr().err


def test_bad_file_is_a_clear_error(tmp_path, capsys):
    path = tmp_path / "broken.params"
    path.write_text("1\t1\tUUV_ROLL_P\tabc\t9\n")
    assert main(["params", "check", str(path), "--connect", "udpin://127.0.0.1:1"]) == 2
    assert "broken.params:1" in capsys.readouterr().err
