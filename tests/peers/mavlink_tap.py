"""pymavlink as a ground station on the controller's MAVLink stream.

It stands between the controller and the vehicle (firmware-sim) as a UDP relay on
loopback: the controller's `[mavlink] endpoint` points at --listen, every datagram is
forwarded unchanged to --vehicle and every reply back to the controller. Each datagram
of both directions is decoded by pymavlink's MAVLink 2 parser with CRC checking on, so a
frame with a bad checksum, an unknown id or a truncated body fails the check.

For --seconds after the controller's first setpoint it checks the controller's stream:
- only MAVLink 2 frames, all from the controller's system and component;
- the message ids seen, and that nothing else is sent;
- HEARTBEAT at 1 Hz (0.7..1.4 Hz), MAV_TYPE_ONBOARD_CONTROLLER;
- gimbal mode: GIMBAL_MANAGER_SET_PITCHYAW at >= 10 Hz, flags ROLL_LOCK | PITCH_LOCK |
  YAW_IN_VEHICLE_FRAME, addressed to the gimbal manager, angles within the limits the
  gimbal manager announced (GIMBAL_MANAGER_INFORMATION, decoded from the vehicle's side)
  and rates NaN (not controlled);
- drone mode: SET_POSITION_TARGET_LOCAL_NED at >= 10 Hz, LOCAL_NED, type_mask 2048 (position, velocity, acceleration, yaw)
  (position, velocity, yaw), inside the controller's geofence around the subject centre,
  speed within max_speed_m_s, the fields the mask ignores NaN ("not controlled"), and no
  SET_POSITION_TARGET_LOCAL_NED at all in gimbal mode; the camera's pitch goes as
  GIMBAL_MANAGER_SET_PITCHYAW, checked as in gimbal mode.

Prints "tap: listening on HOST:PORT" on stderr once bound; the last stdout line is a
JSON report. Exit status 0 when every check passed, 1 otherwise (assertion message on
stderr).
"""

import argparse
import json
import math
import select
import socket
import sys
import time
import tomllib

from pymavlink.dialects.v20 import common as mavlink2

MSG = mavlink2
GIMBAL_FLAGS = (
    MSG.GIMBAL_MANAGER_FLAGS_ROLL_LOCK
    | MSG.GIMBAL_MANAGER_FLAGS_PITCH_LOCK
    | MSG.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME
)
TYPE_MASK = 2048
# What a companion controller may send (commands: gimbal configure, request message,
# set mode / arm only if its config allows; status texts for a ground station).
ALLOWED_IDS = {
    MSG.MAVLINK_MSG_ID_HEARTBEAT,
    MSG.MAVLINK_MSG_ID_STATUSTEXT,
    MSG.MAVLINK_MSG_ID_COMMAND_LONG,
    MSG.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_PITCHYAW,
    MSG.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
}


class Parser:
    """A pymavlink MAVLink 2 parser that raises on any bad frame."""

    def __init__(self, side):
        self.side = side
        self.mav = mavlink2.MAVLink(None)
        self.mav.robust_parsing = False
        self.frames = 0

    def parse(self, data):
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink2.MAVError as e:
            raise AssertionError(f"{self.side}: pymavlink rejected a frame: {e}") from e
        self.frames += len(msgs)
        return msgs


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--listen", required=True, help="HOST:PORT the controller sends to")
    ap.add_argument("--vehicle", required=True, help="HOST:PORT of firmware-sim (udpin)")
    ap.add_argument("--mode", choices=["gimbal", "drone"], required=True)
    ap.add_argument("--config", required=True, help="the controller's TOML config")
    ap.add_argument("--sim-config", required=True, help="firmware-sim's TOML config")
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--timeout", type=float, default=60.0)
    args = ap.parse_args()
    with open(args.config, "rb") as f:
        cfg = tomllib.load(f)
    with open(args.sim_config, "rb") as f:
        sim_cfg = tomllib.load(f)
    link = cfg["mavlink"]

    host, port = args.listen.rsplit(":", 1)
    vhost, vport = args.vehicle.rsplit(":", 1)
    vehicle_addr = (vhost, int(vport))
    down = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # controller side
    down.bind((host, int(port)))
    up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # vehicle side
    up.bind(("127.0.0.1", 0))
    print(f"tap: listening on {host}:{port}", file=sys.stderr, flush=True)

    ctl_parser, veh_parser = Parser("controller"), Parser("vehicle")
    controller_addr = None
    ids_seen = {}
    heartbeats, setpoints = [], []
    manager_info = None
    manager_component = None
    first_setpoint = None
    start = time.monotonic()
    while True:
        now = time.monotonic()
        if first_setpoint is not None and now - first_setpoint >= args.seconds:
            break
        assert now - start < args.timeout, (
            f"no {args.seconds} s of setpoints within {args.timeout} s "
            f"(ids seen {sorted(ids_seen)}, {ctl_parser.frames} frames)"
        )
        ready, _, _ = select.select([down, up], [], [], 0.1)
        for sock in ready:
            data, addr = sock.recvfrom(4096)
            t = time.monotonic()
            if sock is down:
                controller_addr = addr
                up.sendto(data, vehicle_addr)
                assert data[0] == 0xFD, f"controller sent a non-MAVLink-2 frame: {data[:12].hex()}"
                for m in ctl_parser.parse(data):
                    h = m.get_header()
                    assert (h.srcSystem, h.srcComponent) == (
                        link["system_id"],
                        link["component_id"],
                    ), f"frame from {h.srcSystem}:{h.srcComponent}: {m}"
                    mid = m.get_msgId()
                    if first_setpoint is not None:
                        ids_seen[mid] = ids_seen.get(mid, 0) + 1
                    if mid == MSG.MAVLINK_MSG_ID_HEARTBEAT:
                        if first_setpoint is not None:
                            heartbeats.append((t, m))
                    elif mid in (
                        MSG.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_PITCHYAW,
                        MSG.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
                    ):
                        if first_setpoint is None:
                            first_setpoint = t
                            ids_seen[mid] = 1
                        setpoints.append((t, m))
                    else:
                        assert mid in ALLOWED_IDS, f"unexpected message from the controller: {m}"
            else:
                if controller_addr is not None:
                    down.sendto(data, controller_addr)
                for m in veh_parser.parse(data):
                    if m.get_msgId() == MSG.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION:
                        manager_info = m
                        manager_component = m.get_srcComponent()

    window = args.seconds
    report = {
        "mode": args.mode,
        "window_s": window,
        "controller_frames": ctl_parser.frames,
        "vehicle_frames": veh_parser.frames,
        "ids_seen": {str(k): v for k, v in sorted(ids_seen.items())},
        "heartbeats": len(heartbeats),
        "setpoints": len(setpoints),
    }
    assert set(ids_seen) <= ALLOWED_IDS, f"ids {sorted(ids_seen)} beyond {sorted(ALLOWED_IDS)}"
    assert MSG.MAVLINK_MSG_ID_HEARTBEAT in ids_seen, "no HEARTBEAT in the window"

    # HEARTBEAT at 1 Hz.
    hb_t = [t for t, _ in heartbeats]
    assert len(hb_t) >= 3, f"{len(hb_t)} heartbeats in {window} s"
    hb_hz = (len(hb_t) - 1) / (hb_t[-1] - hb_t[0])
    report["heartbeat_hz"] = hb_hz
    assert 0.7 <= hb_hz <= 1.4, f"HEARTBEAT at {hb_hz:.2f} Hz, expected ~1 Hz"
    for _, hb in heartbeats:
        assert hb.type == MSG.MAV_TYPE_ONBOARD_CONTROLLER, f"heartbeat type {hb.type}"

    gimbal_sps = [(t, m) for t, m in setpoints
                  if m.get_msgId() == MSG.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_PITCHYAW]
    position_sps = [(t, m) for t, m in setpoints
                    if m.get_msgId() == MSG.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED]
    report["gimbal_setpoints"] = len(gimbal_sps)
    report["position_setpoints"] = len(position_sps)
    streamed = gimbal_sps if args.mode == "gimbal" else position_sps
    if args.mode == "gimbal":
        assert not position_sps, f"{len(position_sps)} position targets to a gimbal rig"

    # The mode's setpoint stream: rate and gaps.
    assert len(streamed) >= 2, f"{len(streamed)} {args.mode} setpoints in {window} s"
    sp_t = [t for t, _ in streamed]
    sp_hz = (len(sp_t) - 1) / (sp_t[-1] - sp_t[0])
    gaps = [b - a for a, b in zip(sp_t, sp_t[1:])]
    report["setpoint_hz"] = sp_hz
    report["setpoint_max_gap_s"] = max(gaps)
    assert sp_hz >= 10.0, f"{args.mode} setpoints at {sp_hz:.1f} Hz (< 10 Hz)"

    if gimbal_sps:
        assert manager_info is not None, "the vehicle never sent GIMBAL_MANAGER_INFORMATION"
        limits = {
            "pitch": (manager_info.pitch_min, manager_info.pitch_max),
            "yaw": (manager_info.yaw_min, manager_info.yaw_max),
        }
        report["manager_limits_rad"] = limits
        pitches, yaws = [], []
        for _, m in gimbal_sps:
            assert m.flags == GIMBAL_FLAGS, f"flags {m.flags}, expected {GIMBAL_FLAGS}: {m}"
            assert (m.target_system, m.target_component) == (
                link["target_system"],
                # The configured manager, or else the one that answered (discovery).
                link.get("gimbal_component", manager_component),
            ), m
            assert m.gimbal_device_id == 0, m
            assert math.isnan(m.pitch_rate) and math.isnan(m.yaw_rate), f"rates not NaN: {m}"
            lo, hi = limits["pitch"]
            assert lo <= m.pitch <= hi, f"pitch {m.pitch} outside [{lo}, {hi}]"
            lo, hi = limits["yaw"]
            assert lo <= m.yaw <= hi, f"yaw {m.yaw} outside [{lo}, {hi}]"
            pitches.append(m.pitch)
            yaws.append(m.yaw)
        report["pitch_range_rad"] = [min(pitches), max(pitches)]
        report["yaw_range_rad"] = [min(yaws), max(yaws)]
    if position_sps:
        motion = cfg["motion"]
        fence = motion["geofence"]
        centre = sim_cfg["vehicle"]["geofence"]["subject_centre_ned_m"]
        alts, dists, speeds = [], [], []
        for _, m in position_sps:
            assert m.type_mask == TYPE_MASK, f"type_mask {m.type_mask}, expected {TYPE_MASK}"
            assert m.coordinate_frame == MSG.MAV_FRAME_LOCAL_NED, m
            assert (m.target_system, m.target_component) == (
                link["target_system"],
                link["target_component"],
            ), m
            used = [m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw]
            assert all(math.isfinite(v) for v in used), f"a controlled field is not finite: {m}"
            assert math.isnan(m.yaw_rate), f"ignored field yaw_rate = {m.yaw_rate}, not NaN: {m}"
            a = math.hypot(m.afx, m.afy, m.afz)
            assert a <= motion["max_accel_m_s2"] + 1e-6, f"acceleration {a} m/s^2"
            alt = -m.z
            assert fence["min_altitude_m"] <= alt <= fence["max_altitude_m"], (
                f"altitude {alt} m outside the geofence {fence}"
            )
            d = math.dist([m.x, m.y], centre[:2])
            assert d >= fence["min_distance_m"], f"{d} m from the subject (< {fence})"
            v = math.hypot(m.vx, m.vy, m.vz)
            assert v <= motion["max_speed_m_s"] + 1e-6, f"speed {v} m/s"
            assert -math.pi - 1e-6 <= m.yaw <= math.pi + 1e-6, f"yaw {m.yaw}"
            alts.append(alt)
            dists.append(d)
            speeds.append(v)
        report["altitude_range_m"] = [min(alts), max(alts)]
        report["distance_range_m"] = [min(dists), max(dists)]
        report["max_speed_m_s"] = max(speeds)
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except AssertionError as e:
        print(f"tap: check failed: {e}", file=sys.stderr)
        sys.exit(1)
