import math
import struct

import pytest

from sitl.msgs import STATE_STRUCT, StateDecodeError, VehicleState
from sitl.params import INT32, PARAM_SPECS, ParamError, Params
from sitl.telemetry import decode_param, param_value


def test_that_params_validate_names_and_ranges():
    p = Params({"MPC_XY_VEL_MAX": 18.0})
    assert p.MPC_XY_VEL_MAX == 18.0
    with pytest.raises(ParamError, match="unknown parameter 'NOPE'"):
        p.set("NOPE", 1)
    with pytest.raises(ParamError, match="outside"):
        p.set("MPC_TILTMAX_AIR", 120)
    with pytest.raises(ParamError):
        p.set("COM_OF_LOSS_T", math.nan)
    assert p.set("SYS_AUTOSTART", 4001.4) == 4001.0  # ints are rounded
    assert p.MPC_XY_VEL_MAX >= 18.0  # the 17 m/s course is flyable with the defaults
    assert {s.name for s in PARAM_SPECS} >= {"SYS_AUTOSTART", "MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "COM_DISARM_LAND", "MPC_TILTMAX_AIR"}


def test_that_int_params_are_bytewise_encoded_both_ways():
    spec = Params.spec("SYS_AUTOSTART")
    assert spec.type == INT32
    wire = param_value(spec, 4001, 0, 1).param_value
    assert struct.pack("<f", wire) == struct.pack("<i", 4001)
    assert decode_param(spec, wire) == 4001.0


def test_that_vehicle_state_round_trips_and_rejects_bad_payloads():
    s = VehicleState(t_us=123_456_789, pos_ned_m=(1.0, -2.0, -3.0), vel_ned_m_s=(4.0, 5.0, 6.0),
                     q_frd_to_ned=(1.0, 0.0, 0.0, 0.0), rates_frd_rad_s=(0.1, 0.2, 0.3), acc_ned_m_s2=(0.0, 0.0, 9.8),
                     armed=True, nav_state=14, landed=False, collided=True, seq=7)
    raw = s.encode()
    assert len(raw) == STATE_STRUCT.size == 148
    assert VehicleState.decode(raw) == s
    with pytest.raises(StateDecodeError, match="147 bytes"):
        VehicleState.decode(raw[:-1])
    with pytest.raises(StateDecodeError, match="magic"):
        VehicleState.decode(b"\x00\x00" + raw[2:])
