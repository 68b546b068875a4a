"""A ground station written against pymavlink alone, as it comes: the vehicle is a PX4 quadrotor in its heartbeat,
every mode it passes through decodes with pymavlink's own PX4 map, modes are set by name (MAV_CMD_DO_SET_MODE
and SET_MODE), the parameter protocol serves and refuses, MAVFTP is refused at once, and the status messages a
ground station reads arrive."""

import math
import struct
import time

import pymavlink  # noqa: F401 - required: a missing install must fail, not skip

from flightsim.benchmarks.gcs_clients import PymavlinkGcs, VehicleThread  # noqa: E402
from flightsim.benchmarks.gcs_flights import pymavlink_modes_flight  # noqa: E402
from flightsim.benchmarks.ports import free_udp_ports  # noqa: E402

FTP_CAPABILITY, PARAM_ERROR_DOES_NOT_EXIST, PARAM_ERROR_OUT_OF_RANGE = 32, 1, 2
GEOFENCE_BIT = 1048576


def test_identity_and_every_mode_decoded_by_pymavlink():
    res = pymavlink_modes_flight(speedup=10.0)
    assert res["gcs_identity_ok"], res
    assert res["heartbeat"]["type"] == 2 and res["heartbeat"]["autopilot"] == 12  # QUADROTOR, PX4
    assert res["acks"]["POSCTL"] == 3, res  # a PX4 mode this vehicle does not fly: UNSUPPORTED
    assert res["modes_decoded"], res
    assert res["modes_seen"][:4] == ["LOITER", "TAKEOFF", "LOITER", "MISSION"], res["modes_seen"]
    assert {"MISSION", "LOITER", "LAND"} <= set(res["modes_seen"][3:])


def _int_bits(v: float) -> int:
    return struct.unpack("<i", struct.pack("<f", v))[0]


def test_params_ftp_and_status_messages():
    port, = free_udp_ports(1)
    with VehicleThread(connect=f"udpout://127.0.0.1:{port}", speedup=10.0, takeoff_alt_m=10.0) as v:
        g = PymavlinkGcs(port)
        try:
            g.identity()
            params = g.param_list()
            for name in ("MIS_TAKEOFF_ALT", "RTL_RETURN_ALT", "MPC_XY_CRUISE", "GF_MAX_HOR_DIST", "COM_DL_LOSS_T",
                         "COM_LOW_BAT_ACT", "BAT_CRIT_THR", "BAT1_CAPACITY"):
                assert name in params, (name, sorted(params))
            assert params["MIS_TAKEOFF_ALT"].param_value == 10.0
            assert params["COM_DL_LOSS_T"].param_type == 6 and _int_bits(params["COM_DL_LOSS_T"].param_value) == 20

            ok = g.param_set("MIS_TAKEOFF_ALT", 7.5)
            assert ok.get_type() == "PARAM_VALUE" and ok.param_value == 7.5 and v.ap.takeoff_alt_m == 7.5
            # the parameter protocol is unacknowledged over UDP: a ground station resends on a timeout (QGC does),
            # and a loaded machine can drop the answer from the loopback socket's buffer
            unknown = g.param_set("NO_SUCH_PARAM", 1.0) or g.param_set("NO_SUCH_PARAM", 1.0)
            assert unknown is not None, (v.ap.events[-6:], g.texts, v.ap.link.received, v.ap.link.sent)
            assert unknown.get_type() == "PARAM_ERROR" and unknown.error == PARAM_ERROR_DOES_NOT_EXIST
            bad = g.param_set("MPC_XY_CRUISE", 500.0)
            assert bad.get_type() == "PARAM_ERROR" and bad.error == PARAM_ERROR_OUT_OF_RANGE
            assert v.ap.params["MPC_XY_CRUISE"] == 5.0 and v.ap.executor.speed == 5.0
            assert any("NO_SUCH_PARAM" in t for t in g.texts + [e for e in v.ap.events])

            # MAVFTP: not in the capabilities, and a request is refused at once instead of timing out
            g.conn.mav.command_long_send(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)  # REQUEST_MESSAGE AUTOPILOT_VERSION
            av = g.wait("AUTOPILOT_VERSION", 5)
            assert not av.capabilities & FTP_CAPABILITY and av.capabilities & 4  # no FTP; MISSION_INT
            t0 = time.monotonic()
            req = struct.pack("<HBBBBBBI", 7, 0, 4, 0, 0, 0, 0, 0)  # OpenFileRO
            g.conn.mav.file_transfer_protocol_send(0, 1, 1, list(req.ljust(251, b"\0")))
            nak = g.wait("FILE_TRANSFER_PROTOCOL", 3)
            seq, _, opcode, size, req_op = struct.unpack_from("<HBBBB", bytes(nak.payload))
            assert (seq, opcode, req_op) == (8, 129, 4) and time.monotonic() - t0 < 3

            g.last.clear()
            g.pump(3.0)
            for kind in ("ATTITUDE", "VFR_HUD", "GPS_RAW_INT", "SYS_STATUS", "BATTERY_STATUS", "HOME_POSITION",
                         "EXTENDED_SYS_STATE", "MISSION_CURRENT", "GLOBAL_POSITION_INT"):
                assert kind in g.last, (kind, sorted(g.last))
            ss = g.last["SYS_STATUS"]
            # a fence is set (2 km), so its bit is present and healthy: no phantom breach for MAVProxy to report
            assert ss.onboard_control_sensors_health & GEOFENCE_BIT and ss.onboard_control_sensors_present & 1
            assert not ss.onboard_control_sensors_present & 65536  # no RC receiver on this vehicle
            bs = g.last["BATTERY_STATUS"]
            assert bs.battery_remaining == 100 and 16000 < sum(c for c in bs.voltages if c != 65535) < 17000
            hp = g.last["HOME_POSITION"]
            assert math.isclose(hp.latitude * 1e-7, v.ap.home.lat_deg, abs_tol=1e-6)
        finally:
            g.close()


def test_vehicle_listening_on_udpin_answers_the_ground_station_that_calls():
    """`--connect udpin://…`: the vehicle learns its peer from the first datagram and talks back to it."""
    from pymavlink import mavutil

    port, = free_udp_ports(1)
    with VehicleThread(connect=f"udpin://127.0.0.1:{port}", speedup=5.0):
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=246, source_component=190)
        try:
            hb = None
            t_end = time.monotonic() + 10
            while hb is None and time.monotonic() < t_end:
                conn.mav.heartbeat_send(6, 8, 0, 0, 0)
                hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            assert hb is not None and (hb.type, hb.autopilot) == (2, 12)
        finally:
            conn.close()
