#!/usr/bin/env python3
"""Writes the small seed inputs of the fuzz targets into fuzz/seeds/<target>/ from the
project's own files (Panoptic fixtures and data, the shipped weights' header) and from
MAVLink 2 frames built here. Run from anywhere: `python3 fuzz/make_seeds.py`. The seeds
are committed; re-run only when the formats change."""

import json
import struct
from pathlib import Path

FUZZ = Path(__file__).resolve().parent
ROOT = FUZZ.parent
SEEDS = FUZZ / "seeds"


def x25(data: bytes) -> int:
    """CRC-16/MCRF4XX, MAVLink's checksum."""
    crc = 0xFFFF
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def frame(sysid: int, compid: int, msgid: int, payload: bytes, extra_crc=None) -> bytes:
    """A MAVLink 2 frame; with no extra_crc the CRC bytes are left zero (the target's
    mode bit 0 recomputes them)."""
    payload = payload.rstrip(b"\0") or b"\0"
    head = struct.pack("<BBBBBB", len(payload), 0, 0, 7, sysid, compid)
    head += struct.pack("<I", msgid)[:3]
    crc = 0 if extra_crc is None else x25(head + payload + bytes([extra_crc]))
    return b"\xfd" + head + payload + struct.pack("<H", crc)


def mavlink_seeds() -> dict:
    f = lambda *v: struct.pack("<" + "f" * len(v), *v)
    heartbeat = struct.pack("<IBBBBB", 6 << 16, 2, 12, 0x81 | 0x08, 4, 3)
    msgs = {
        "heartbeat": frame(1, 1, 0, heartbeat),
        "local_position_ned": frame(1, 1, 32, struct.pack("<I", 5) + f(1, 2, -3, 0.5, 0, -0.1)),
        "attitude": frame(1, 1, 30, struct.pack("<I", 6) + f(0, 0.1, 1, 0, 0, 0.2)),
        "autopilot_version": frame(1, 1, 148, struct.pack("<QQI", 0xFFFF, 0, 0x01020300)),
        "gimbal_manager_information": frame(
            1, 154, 280, struct.pack("<II", 1, 0x3F) + f(0, 0, -1.5, 0.5, -3, 3) + b"\x9a"
        ),
        "gimbal_manager_status": frame(1, 154, 281, struct.pack("<IIBBBBB", 1, 0, 154, 1, 191, 0, 0)),
        "gimbal_device_attitude_status": frame(
            1, 154, 285,
            struct.pack("<I", 1234) + f(0.92, -0.07, -0.19, 0.35, 0.1, 0.2, 0.3)
            + struct.pack("<IHBB", 0, 32, 0, 0) + f(float("nan"), float("nan")) + b"\0",
        ),
        "command_ack": frame(1, 154, 77, struct.pack("<HBBiBB", 1001, 0, 0, 0, 1, 191)),
        "foreign_system": frame(9, 1, 0, heartbeat),
    }
    seeds = {name: b"\x01" + m for name, m in msgs.items()}
    seeds["stream"] = b"\x01" + b"".join(msgs.values())
    # As sent, with a real CRC (HEARTBEAT's CRC_EXTRA is 50), after some garbage.
    seeds["raw_heartbeat"] = b"\x00\x13\x37\xfd" + frame(1, 1, 0, heartbeat, extra_crc=50)
    return seeds


def observation_seeds() -> dict:
    # Edits: opcode, target byte, value (see fuzz_targets/observation.rs).
    small = lambda v: b"\x00" + struct.pack("<b", v)
    return {
        "one_person": b"\x07\x00" + small(1),
        "free_camera_two_people": b"\x06\x00" + small(-1) + b"\x07\x00" + small(2)
        + b"\x04\x01" + small(100),
        "times": b"\x02\x00" + struct.pack("<Q", 10**9) + b"\x03\x00" + struct.pack("<Q", 10**6),
        "detection_values": b"\x07\x00" + small(3) + b"\x0b\x01" + small(8)
        + b"\x0d\x02\x05" + small(16) + b"\x0e\x02\x11" + small(-40),
    }


def panoptic_seeds() -> dict:
    seeds = {}
    for p in sorted((ROOT / "src/data").glob("body3DScene_*.json")):
        seeds[p.stem] = p.read_bytes()
    fixture = ROOT / "tests/fixtures/panoptic/160906_band1"
    for p in sorted((fixture / "hdPose3d_stage1_coco19").glob("*.json"))[:1]:
        seeds["fixture_" + p.stem] = p.read_bytes()
    calib = json.loads((fixture / "calibration_160906_band1.json").read_text())
    hd = [c for c in calib["cameras"] if c.get("type") == "hd"][:1]
    vga = [c for c in calib["cameras"] if c.get("type") == "vga"][:1]
    for name, cams in [("calibration_hd", hd), ("calibration_vga_hd", vga + hd)]:
        seeds[name] = json.dumps({"calibDataSource": calib.get("calibDataSource"), "cameras": cams}, indent=1).encode()
    return seeds


def safetensors_seeds() -> dict:
    blob = (ROOT / "models/pose-drl-s.safetensors").read_bytes()
    (n,) = struct.unpack("<Q", blob[:8])
    header = json.loads(blob[8 : 8 + n])
    seeds = {"pose_drl_s_head": blob[: 8 + n + 256]}
    # Every tensor present, f32, one value each: a small file that fails on shapes.
    names = [k for k in header if k != "__metadata__"]
    small = {"__metadata__": header["__metadata__"]}
    for i, name in enumerate(sorted(names)):
        small[name] = {"dtype": "F32", "shape": [1], "data_offsets": [4 * i, 4 * i + 4]}
    text = json.dumps(small, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    seeds["every_tensor_one_value"] = struct.pack("<Q", len(text)) + text + struct.pack("<f", 0.5) * len(names)
    return seeds


def main() -> None:
    for target, seeds in [
        ("mavlink_input", mavlink_seeds()),
        ("observation", observation_seeds()),
        ("panoptic_json", panoptic_seeds()),
        ("safetensors_weights", safetensors_seeds()),
    ]:
        d = SEEDS / target
        d.mkdir(parents=True, exist_ok=True)
        for name, data in seeds.items():
            (d / name).write_bytes(data)
        print(f"{target}: {len(seeds)} seeds, {sum(map(len, seeds.values()))} bytes")


if __name__ == "__main__":
    main()
