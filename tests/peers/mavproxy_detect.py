"""MAVProxy (PyPI `MAVProxy`, non-interactive daemon) detecting the vehicle.

Starts `mavproxy.py --master=udpout:<--vehicle> --out=udpout:<listener> --daemon
--non-interactive --no-state` and checks, within --timeout seconds, that:
- MAVProxy reports the vehicle ("Detected vehicle SYS:COMP on link 0" and "online
  system SYS"), decodes its PX4 mode from the heartbeat ("Mode --mode") and, with
  --armed, reports it armed ("ARMED");
- MAVProxy forwards the vehicle's HEARTBEAT to its --out port, where pymavlink decodes
  it (CRC checked): system --system-id, the autopilot component, with the expected
  autopilot (PX4) and vehicle type (--mav-type, a MAV_TYPE name).

Exit status 0 when both held, 1 otherwise. The last stdout line is a JSON report.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", required=True, help="HOST:PORT of firmware-sim (udpin)")
    ap.add_argument("--system-id", type=int, default=1)
    ap.add_argument("--component-id", type=int, default=1)
    ap.add_argument("--mav-type", default="MAV_TYPE_QUADROTOR")
    ap.add_argument("--mode", default="LOITER", help="flight mode MAVProxy should report")
    ap.add_argument("--armed", action="store_true", help="the vehicle should be armed")
    ap.add_argument("--timeout", type=float, default=30.0)
    args = ap.parse_args()
    want_type = getattr(mavlink2, args.mav_type)

    # The listener for MAVProxy's --out, on a free port of its own.
    listener = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="common")
    out_port = listener.port.getsockname()[1]
    mavproxy = os.path.join(os.path.dirname(sys.executable), "mavproxy.py")
    workdir = tempfile.mkdtemp(prefix="mavproxy-")
    cmd = [
        sys.executable,
        mavproxy,
        f"--master=udpout:{args.vehicle}",
        f"--out=udpout:127.0.0.1:{out_port}",
        "--daemon",
        "--non-interactive",
        "--no-state",
        "--mav20",
        "--source-system=250",
        # The console-only modules (the map, graph and GUI ones need packages the venv
        # leaves out).
        "--default-modules=link,signing,log,wp,rally,fence,ftp,param,relay,tuneopt,arm,"
        "mode,calibration,rc,auxopt,misc,cmdlong,battery,terrain,output",
    ]
    proc = subprocess.Popen(
        cmd, cwd=workdir, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, bufsize=1,
    )
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    detected = f"Detected vehicle {args.system_id}:{args.component_id} on link 0"
    online = f"online system {args.system_id}"
    wanted = [detected, online, f"Mode {args.mode}"] + (["ARMED"] if args.armed else [])
    heartbeat = None
    deadline = time.monotonic() + args.timeout
    try:
        while time.monotonic() < deadline:
            text = "".join(lines)
            if heartbeat is None:
                m = listener.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
                if m is not None and (m.get_srcSystem(), m.get_srcComponent()) == (
                    args.system_id, args.component_id
                ):
                    heartbeat = m
            else:
                time.sleep(0.05)
            if heartbeat is not None and all(w in text for w in wanted):
                break
            assert proc.poll() is None, f"mavproxy.py exited with {proc.returncode}: {text}"
        text = "".join(lines)
        for w in wanted:
            assert w in text, f"MAVProxy never printed {w!r} in {args.timeout} s: {text}"
        assert "Failed to load module" not in text, text
        assert heartbeat is not None, f"no HEARTBEAT of {args.system_id}:{args.component_id} forwarded"
        assert heartbeat.autopilot == mavlink2.MAV_AUTOPILOT_PX4, f"autopilot {heartbeat.autopilot}"
        assert heartbeat.type == want_type, f"type {heartbeat.type}, expected {args.mav_type}"
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    print(json.dumps({
        "mavproxy_lines": [l.rstrip() for l in lines if any(w in l for w in wanted)],
        "heartbeat": {"type": heartbeat.type, "autopilot": heartbeat.autopilot,
                      "custom_mode": heartbeat.custom_mode, "base_mode": heartbeat.base_mode},
    }))
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except AssertionError as e:
        print(f"mavproxy_detect: check failed: {e}", file=sys.stderr)
        sys.exit(1)
