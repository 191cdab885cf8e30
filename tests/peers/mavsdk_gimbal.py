"""MAVSDK (the PyPI `mavsdk` package: the MAVSDK C++ library, in-process) flying the
vehicle's gimbal as a ground station would.

1. Connects to --url and waits for an autopilot system (discovery from its HEARTBEAT);
   checks the system id, autopilot type and that MAVSDK found a gimbal.
2. Takes primary control of the gimbal (MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE) and waits
   until MAVSDK's control status shows it in control.
3. For each (pitch, yaw) target, sets the angles with the given --send-mode (ONCE:
   MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW; STREAM: GIMBAL_MANAGER_SET_ATTITUDE) and reads the
   attitude back (GIMBAL_DEVICE_ATTITUDE_STATUS) until it is within --tolerance degrees
   of the target, failing after --timeout seconds.
4. Releases control and waits until nobody is shown in control.

Exit status 0 when every step passed, 1 otherwise (the step on stderr). The last stdout
line is a JSON report.
"""

import argparse
import json
import sys
import time

import mavsdk
from mavsdk.plugins.gimbal import ControlMode, Gimbal, GimbalMode, SendMode


def wait_for(what, timeout, probe, period=0.05):
    """Polls `probe` until it returns a true value; fails naming `what` on timeout."""
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        try:
            last = probe()
        except mavsdk.MavsdkError as e:
            last = e
        else:
            if last:
                return last
        time.sleep(period)
    raise AssertionError(f"timed out after {timeout} s waiting for {what} (last: {last})")


def angle_error(a, b):
    """|a - b| in degrees, the short way round."""
    return abs((a - b + 180.0) % 360.0 - 180.0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", required=True, help="MAVSDK connection URL, e.g. udpout://127.0.0.1:14580")
    ap.add_argument("--system-id", type=int, default=1)
    ap.add_argument("--target", action="append", default=[], help="PITCH,YAW in degrees")
    ap.add_argument("--send-mode", choices=["once", "stream"], default="once")
    ap.add_argument("--tolerance", type=float, default=1.0, help="degrees")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds per step")
    args = ap.parse_args()
    targets = [tuple(float(v) for v in t.split(",")) for t in args.target] or [(-20.0, 30.0)]

    # A ground station (MAVSDK picks sysid 245, compid 190 for this type).
    config = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    sdk = mavsdk.Mavsdk(config)
    result = sdk.add_any_connection(args.url)
    assert result == mavsdk.ConnectionResult.SUCCESS, f"add_any_connection({args.url}): {result}"
    system = sdk.first_autopilot(args.timeout)
    assert system is not None, f"MAVSDK found no autopilot on {args.url} in {args.timeout} s"
    assert system.get_system_id() == args.system_id, f"system id {system.get_system_id()}"
    report = {
        "mavsdk_version": sdk.version(),
        "system_id": system.get_system_id(),
        "autopilot": str(system.autopilot_type()),
        "vehicle": str(system.vehicle_type()),
        "components": system.component_ids(),
    }
    wait_for("has_gimbal()", args.timeout, system.has_gimbal)
    gimbal = Gimbal(system)
    gimbals = wait_for("a gimbal in gimbal_list()", args.timeout, lambda: gimbal.gimbal_list().gimbals)
    g = gimbals[0]
    report["gimbal"] = {
        "gimbal_id": g.gimbal_id,
        "vendor": g.vendor_name,
        "model": g.model_name,
        "manager_component": g.gimbal_manager_component_id,
        "device_id": g.gimbal_device_id,
    }
    gid = g.gimbal_id

    gimbal.take_control(gid, ControlMode.PRIMARY)
    wait_for(
        "primary control",
        args.timeout,
        lambda: gimbal.get_control_status(gid).control_mode == ControlMode.PRIMARY,
    )

    send_mode = SendMode.ONCE if args.send_mode == "once" else SendMode.STREAM
    reached = []
    for pitch, yaw in targets:
        start = time.monotonic()
        last = {}

        def at_target():
            if send_mode == SendMode.STREAM:
                gimbal.set_angles(gid, 0.0, pitch, yaw, GimbalMode.YAW_FOLLOW, send_mode)
            e = gimbal.get_attitude(gid).euler_angle_forward
            last.update(pitch=e.pitch_deg, yaw=e.yaw_deg)
            return (
                angle_error(e.pitch_deg, pitch) <= args.tolerance
                and angle_error(e.yaw_deg, yaw) <= args.tolerance
            )

        gimbal.set_angles(gid, 0.0, pitch, yaw, GimbalMode.YAW_FOLLOW, send_mode)
        wait_for(f"the attitude to reach pitch {pitch} deg, yaw {yaw} deg", args.timeout, at_target)
        reached.append(
            {"target_deg": [pitch, yaw], "attitude_deg": [last["pitch"], last["yaw"]],
             "seconds": round(time.monotonic() - start, 3)}
        )
    report["reached"] = reached

    gimbal.release_control(gid)
    wait_for(
        "control released",
        args.timeout,
        lambda: gimbal.get_control_status(gid).control_mode == ControlMode.NONE,
    )
    print(json.dumps(report))
    sdk.destroy()
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except (AssertionError, mavsdk.MavsdkError) as e:
        print(f"mavsdk_gimbal: check failed: {e}", file=sys.stderr)
        sys.exit(1)
