"""pymavlink as a ground station reading the controller's STATUSTEXT messages.

It stands between the controller and the vehicle (firmware-sim) as a UDP relay on
loopback, as tests/peers/mavlink_tap.py does, and decodes every frame of both
directions with pymavlink's MAVLink 2 parser, CRC checks on. It reassembles the
controller's STATUSTEXT chunks (id, chunk_seq) as MAVProxy does and:
1. waits for the start text ("active-pose: started", MAV_SEVERITY_INFO);
2. after 50 setpoints, stops relaying the vehicle's frames to the controller, so that
   the controller loses the vehicle's heartbeat, until the controller says so
   ("vehicle lost", MAV_SEVERITY_ERROR);
3. relays again until the controller says the vehicle is back (MAV_SEVERITY_NOTICE),
   then prints "gcs: vehicle back" on stderr;
4. waits for the stop text ("active-pose: stopped", MAV_SEVERITY_INFO), sent when the
   controller is stopped (SIGINT from the test).

Checks: every STATUSTEXT comes from the controller's system and component, each text
field holds at most 50 bytes, a single message has id 0, and chunked ones have a
non-zero id and consecutive chunk_seq from 0. Prints "gcs: listening on HOST:PORT"
once bound; the last stdout line is a JSON report of the texts read. Exit status 0
when every check passed, 1 otherwise (assertion message on stderr).
"""

import argparse
import json
import select
import socket
import sys
import time
import tomllib

from pymavlink.dialects.v20 import common as mavlink2

MSG = mavlink2
# The texts looked for (prefixes).
STARTED = "active-pose: started"
LOST = "active-pose: vehicle lost"
BACK = "active-pose: vehicle back"
STOPPED = "active-pose: stopped"
SETPOINT_IDS = {
    MSG.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_PITCHYAW,
    MSG.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
}


class Texts:
    """Reassembles STATUSTEXT chunks: a chunk shorter than 50 bytes, or id 0, ends a text."""

    def __init__(self):
        self.pending = {}
        self.done = []

    def add(self, m, t):
        raw = bytes(m.text, "utf-8") if isinstance(m.text, str) else bytes(m.text)
        raw = raw.split(b"\0", 1)[0]
        assert len(raw) <= 50, f"text field of {len(raw)} bytes: {m}"
        if m.id == 0:
            assert m.chunk_seq == 0, f"a single text with chunk_seq {m.chunk_seq}: {m}"
            self.done.append((t, m.severity, raw.decode("utf-8"), 1))
            return
        chunks = self.pending.setdefault(m.id, [])
        assert m.chunk_seq == len(chunks), f"chunk {m.chunk_seq} after {len(chunks)}: {m}"
        chunks.append(raw)
        if len(raw) < 50:
            del self.pending[m.id]
            text = b"".join(chunks).decode("utf-8")
            self.done.append((t, m.severity, text, len(chunks)))

    def find(self, prefix):
        for i, (_, sev, text, _) in enumerate(self.done):
            if text.startswith(prefix):
                return i, sev
        return None


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--listen", required=True, help="HOST:PORT the controller sends to")
    ap.add_argument("--vehicle", required=True, help="HOST:PORT of firmware-sim (udpin)")
    ap.add_argument("--config", required=True, help="the controller's TOML config")
    ap.add_argument("--timeout", type=float, default=90.0)
    args = ap.parse_args()
    with open(args.config, "rb") as f:
        link = tomllib.load(f)["mavlink"]
    own = (link["system_id"], link["component_id"])

    host, port = args.listen.rsplit(":", 1)
    vhost, vport = args.vehicle.rsplit(":", 1)
    vehicle_addr = (vhost, int(vport))
    down = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # controller side
    down.bind((host, int(port)))
    up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # vehicle side
    up.bind(("127.0.0.1", 0))
    print(f"gcs: listening on {host}:{port}", file=sys.stderr, flush=True)

    ctl = mavlink2.MAVLink(None)
    ctl.robust_parsing = False
    veh = mavlink2.MAVLink(None)
    veh.robust_parsing = False
    texts = Texts()
    controller_addr = None
    setpoints = 0
    phase = "start"  # start -> stream -> blackout -> recover -> stop -> done
    dropped = 0
    start = time.monotonic()
    while phase != "done":
        assert time.monotonic() - start < args.timeout, (
            f"stuck in phase {phase!r} after {args.timeout} s; texts {texts.done}"
        )
        ready, _, _ = select.select([down, up], [], [], 0.1)
        for sock in ready:
            data, addr = sock.recvfrom(4096)
            t = time.monotonic()
            if sock is down:
                controller_addr = addr
                up.sendto(data, vehicle_addr)
                for m in ctl.parse_buffer(data) or []:
                    h = m.get_header()
                    assert (h.srcSystem, h.srcComponent) == own, f"frame from {h}: {m}"
                    if m.get_msgId() in SETPOINT_IDS:
                        setpoints += 1
                    elif m.get_msgId() == MSG.MAVLINK_MSG_ID_STATUSTEXT:
                        texts.add(m, t)
            else:
                veh.parse_buffer(data)
                if phase == "blackout":
                    dropped += 1
                elif controller_addr is not None:
                    down.sendto(data, controller_addr)
        if phase == "start" and texts.find(STARTED) is not None:
            phase, setpoints = "stream", 0
        elif phase == "stream" and setpoints >= 50:
            phase = "blackout"
            print("gcs: dropping the vehicle's frames", file=sys.stderr, flush=True)
        elif phase == "blackout" and texts.find(LOST) is not None:
            phase = "recover"
        elif phase == "recover" and texts.find(BACK) is not None:
            phase = "stop"
            print("gcs: vehicle back", file=sys.stderr, flush=True)
        elif phase == "stop" and texts.find(STOPPED) is not None:
            phase = "done"

    order = [texts.find(w) for w in (STARTED, LOST, BACK, STOPPED)]
    severities = [sev for _, sev in order]
    assert [i for i, _ in order] == sorted(i for i, _ in order), f"order: {texts.done}"
    assert severities == [
        MSG.MAV_SEVERITY_INFO,
        MSG.MAV_SEVERITY_ERROR,
        MSG.MAV_SEVERITY_NOTICE,
        MSG.MAV_SEVERITY_INFO,
    ], f"severities {severities}: {texts.done}"
    assert not texts.pending, f"unfinished chunked texts: {texts.pending}"
    report = {
        "texts": [{"severity": s, "text": x, "chunks": n} for _, s, x, n in texts.done],
        "vehicle_frames_dropped": dropped,
    }
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except AssertionError as e:
        print(f"gcs: check failed: {e}", file=sys.stderr)
        sys.exit(1)
