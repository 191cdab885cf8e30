"""pymavlink as a ground station that signs, against firmware-sim requiring signing.

Phase 1, the vehicle's key (--key, 64 hex digits): pymavlink signs every frame it sends
(HEARTBEAT at 5 Hz as 250:190, then MAV_CMD_REQUEST_MESSAGE for AUTOPILOT_VERSION) and
checks the signature of every frame it receives. It must see signed HEARTBEATs from the
autopilot (1:1) and the gimbal (1:154), the AUTOPILOT_VERSION it asked for (so the sim
accepted our signed command), and over --seconds no unsigned frame and no bad signature.

Phase 2, another key (--wrong-key) on the same socket (the sim keeps answering the peer
it learned): every frame from the sim must fail pymavlink's signature check ("Invalid
signature"), none may decode, and the sim must not answer a new request (it rejects
our frames; the Rust test reads its counts from the sim's record).

The last stdout line is a JSON report. Exit status 0 when every check passed, 1
otherwise (assertion message on stderr).
"""

import argparse
import json
import socket
import sys
import time

from pymavlink.dialects.v20 import common as mavlink2

SIGNING_EPOCH = 1420070400


def set_key(mav, key_hex, link_id):
    """Signs outgoing frames with this key and accepts only frames signed with it."""
    mav.signing.secret_key = bytes.fromhex(key_hex)
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = None
    mav.signing.link_id = link_id
    mav.signing.timestamp = int((max(time.time(), SIGNING_EPOCH) - SIGNING_EPOCH) * 100_000)
    mav.signing.stream_timestamps = {}


def phase(sock, mav, vehicle, seconds, want_answers):
    """Heartbeats and one AUTOPILOT_VERSION request; returns what was received."""
    seen = {
        "messages": 0,
        "signed": 0,
        "unsigned": 0,
        "bad_signature": 0,
        "other_errors": 0,
        "heartbeats_from": [],
        "autopilot_version": 0,
    }
    start = time.monotonic()
    next_beat = start
    asked = False
    while True:
        now = time.monotonic()
        done = now - start >= seconds
        if want_answers:
            ready = (
                {"1:1", "1:154"} <= set(seen["heartbeats_from"])
                and seen["autopilot_version"] > 0
            )
            if done and ready:
                break
            if now - start > 60:
                break
        elif done:
            break
        if now >= next_beat:
            sock.sendto(
                mav.heartbeat_encode(
                    mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0
                ).pack(mav),
                vehicle,
            )
            next_beat += 0.2
            if not asked and (seen["heartbeats_from"] or not want_answers):
                sock.sendto(
                    mav.command_long_encode(
                        1, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0,
                        mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0,
                    ).pack(mav),
                    vehicle,
                )
                asked = True
        try:
            data, _ = sock.recvfrom(4096)
        except socket.timeout:
            continue
        try:
            msgs = mav.parse_buffer(data) or []
        except mavlink2.MAVError as e:
            if "signature" in str(e):
                seen["bad_signature"] += 1
            else:
                seen["other_errors"] += 1
            continue
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                if "signature" in str(m.reason):
                    seen["bad_signature"] += 1
                else:
                    seen["other_errors"] += 1
                continue
            seen["messages"] += 1
            if m.get_signed():
                seen["signed"] += 1
            else:
                seen["unsigned"] += 1
            src = f"{m.get_srcSystem()}:{m.get_srcComponent()}"
            if m.get_type() == "HEARTBEAT" and src not in seen["heartbeats_from"]:
                seen["heartbeats_from"].append(src)
            if m.get_type() == "AUTOPILOT_VERSION":
                seen["autopilot_version"] += 1
    return seen


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicle", required=True, help="HOST:PORT of firmware-sim")
    ap.add_argument("--key", required=True, help="the vehicle's key, 64 hex digits")
    ap.add_argument("--wrong-key", required=True, help="another key, 64 hex digits")
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    host, port = args.vehicle.rsplit(":", 1)
    vehicle = (host, int(port))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    mav = mavlink2.MAVLink(None, srcSystem=250, srcComponent=190)
    mav.robust_parsing = True

    set_key(mav, args.key, 4)
    right = phase(sock, mav, vehicle, args.seconds, want_answers=True)
    set_key(mav, args.wrong_key, 4)
    wrong = phase(sock, mav, vehicle, args.seconds, want_answers=False)
    report = {"right_key": right, "wrong_key": wrong}
    print(json.dumps(report))
    try:
        assert {"1:1", "1:154"} <= set(right["heartbeats_from"]), "no signed heartbeats"
        assert right["autopilot_version"] >= 1, "the sim did not answer our signed request"
        assert right["messages"] > 0 and right["signed"] == right["messages"], right
        assert right["unsigned"] == 0 and right["bad_signature"] == 0, right
        assert right["other_errors"] == 0, right
        assert wrong["messages"] == 0, f"frames decoded with the wrong key: {wrong}"
        assert wrong["bad_signature"] >= 5, f"the sim's frames were not rejected: {wrong}"
    except AssertionError as e:
        print(f"signing peer: {e}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
