"""A perception stack in Python feeding the controller: publishes `Observation`s over
iceoryx2 shared memory with the PyPI `iceoryx2` bindings (0.10.0, the same release as the
controller's Rust crate).

    .venv/bin/python examples/python_perception.py --prefix active-pose --count 100

`active-pose run --config config/gimbal.toml` reads `<[transport] prefix>/observation`;
this script publishes there. The payload is `ctypes` mirrors of the `#[repr(C)]` structs
of `src/messages.rs`, registered under the same iceoryx2 type names
(`active_pose::Observation`), so iceoryx2 matches them by name, size and alignment; the
service settings are those of `src/transport.rs`. Each sample is loaned from shared
memory, zeroed and written in place (3.6 MB, no copy), then sent, and the event service
of the same name is notified, so the controller takes the frame in at once rather than
at its next cycle (without the notification it still does, at its next cycle).

A real perception stack would fill in its detections per camera frame; this example
publishes one synthetic person standing at the rig centre, seen from the camera given by
--camera-index (a rig camera index, or -1 for a free camera), with capture times on
CLOCK_MONOTONIC times --time-scale, the clock the controller reads. --invalid-every N
makes every Nth observation invalid (9 people: more than MAX_PEOPLE), which the
controller must drop and count.

It starts publishing once the controller's loop runs (its first StageTimings on
`<prefix>/stage_timings`), and it reads the StageTimings on: each cycle names the
capture time of the observation it used, so the script counts how many of its valid
observations the controller took in ("echoed").

Prints the payload size and, at the end, a JSON line with what it published. Exit
status 0 when every observation was sent (and, with --require-echo F, at least the
fraction F of the valid ones was seen taken in); 1 with the reason on stderr otherwise (no controller within --timeout, a
size other than --expect-size, a send error, a valid observation never taken in).
"""

import argparse
import ctypes
import json
import math
import sys
import time

import iceoryx2 as iox2

# src/msg/mod.rs
JOINTS = 15
MAX_PEOPLE = 8
FEATURE_DIM = 50
FEATURE_C, FEATURE_H, FEATURE_W = 128, 23, 34
MAP_LEN = FEATURE_C * FEATURE_H * FEATURE_W
FREE_CAMERA = -1


class Detection(ctypes.Structure):
    """`active_pose::Detection`: one person seen by one camera."""

    _fields_ = [
        ("bbox", ctypes.c_float * 4),  # pixels: x0, y0, x1, y1
        ("confidence", ctypes.c_float),  # 0..1
        ("joint_confidence", ctypes.c_float * JOINTS),  # 0..1
        ("occluded", ctypes.c_uint16),  # bit j: joint j hidden behind another person
        ("truncated", ctypes.c_uint16),  # bit j: joint j outside the image
        ("feature", ctypes.c_float * FEATURE_DIM),  # unit-norm appearance feature
        ("pose_mm", (ctypes.c_float * 3) * JOINTS),  # world frame, mm; NaN = not estimated
    ]

    @staticmethod
    def type_name():
        """The iceoryx2 type name of the Rust struct."""
        return "active_pose::Detection"


class Observation(ctypes.Structure):
    """`active_pose::Observation`: one camera frame's perception output."""

    _fields_ = [
        ("sequence", ctypes.c_uint64),  # +1 per frame
        ("frame", ctypes.c_uint64),  # scene frame number
        ("capture_ns", ctypes.c_uint64),  # monotonic clock (scaled), ns
        ("publish_ns", ctypes.c_uint64),
        ("camera_position_mm", ctypes.c_double * 3),  # world frame
        ("camera_orientation", ctypes.c_double * 4),  # unit quaternion w, x, y, z
        ("camera_index", ctypes.c_int32),  # rig camera, or -1
        ("people", ctypes.c_uint32),  # valid detections, 0..=MAX_PEOPLE
        ("map_channels", ctypes.c_uint32),
        ("map_height", ctypes.c_uint32),
        ("map_width", ctypes.c_uint32),
        ("image_size", ctypes.c_uint32 * 2),  # pixels: width, height
        ("detections", Detection * MAX_PEOPLE),
        ("image_map", ctypes.c_float * MAP_LEN),  # C x H x W row-major
        ("crop_maps", (ctypes.c_float * MAP_LEN) * MAX_PEOPLE),
    ]

    @staticmethod
    def type_name():
        """The iceoryx2 type name of the Rust struct."""
        return "active_pose::Observation"


class StageTimings(ctypes.Structure):
    """`active_pose::StageTimings`: the controller's report of one control cycle."""

    _fields_ = [
        ("cycle", ctypes.c_uint64),
        ("deadline_ns", ctypes.c_uint64),
        ("start_ns", ctypes.c_uint64),
        ("stage_ns", ctypes.c_uint32 * 6),
        ("overruns", ctypes.c_uint32),
        ("observation_capture_ns", ctypes.c_uint64),  # capture time of the observation used
        ("observation_publish_ns", ctypes.c_uint64),
        ("observation_receive_ns", ctypes.c_uint64),
        ("setpoint_sent_ns", ctypes.c_uint64),
        ("setpoint_sequence", ctypes.c_int32),  # MAVLink sequence number, -1: none
        ("decision_compute_ns", ctypes.c_uint32),
        ("decision_wait_ns", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name():
        """The iceoryx2 type name of the Rust struct."""
        return "active_pose::StageTimings"


# A standing person at the rig centre (Panoptic world frame: mm, y down, floor y = 0),
# COCO-19 order of src/algo/skeleton.rs's 15 joints: neck, nose, body centre, shoulders,
# elbows, wrists, hips, knees, ankles.
STANDING_MM = [
    (0, -1500, 0), (0, -1650, 60), (0, -1000, 0),
    (-180, -1450, 0), (-200, -1180, 0), (-210, -930, 0),
    (-100, -950, 0), (-100, -500, 0), (-100, -80, 0),
    (180, -1450, 0), (200, -1180, 0), (210, -930, 0),
    (100, -950, 0), (100, -500, 0), (100, -80, 0),
]


def monotonic_ns(scale):
    """The controller's clock: CLOCK_MONOTONIC times the time scale, ns."""
    return int(time.clock_gettime_ns(time.CLOCK_MONOTONIC) * scale)


def fill(obs, seq, camera_index, scale, invalid):
    """Writes one synthetic observation into `obs` (already zeroed)."""
    obs.sequence = seq
    obs.frame = seq
    obs.capture_ns = monotonic_ns(scale)
    obs.camera_position_mm[:] = (0.0, -1500.0, -2750.0)
    obs.camera_orientation[:] = (1.0, 0.0, 0.0, 0.0)
    obs.camera_index = camera_index
    obs.people = MAX_PEOPLE + 1 if invalid else 1
    obs.map_channels, obs.map_height, obs.map_width = FEATURE_C, FEATURE_H, FEATURE_W
    obs.image_size[:] = (1920, 1080)
    d = obs.detections[0]
    d.bbox[:] = (800.0, 200.0, 1100.0, 1000.0)
    d.confidence = 0.9
    for j in range(JOINTS):
        d.joint_confidence[j] = 0.8
        d.pose_mm[j][:] = STANDING_MM[j]
    norm = 1.0 / math.sqrt(FEATURE_DIM)
    for k in range(FEATURE_DIM):
        d.feature[k] = norm
    obs.publish_ns = monotonic_ns(scale)


def service(node, prefix, topic, payload):
    """`<prefix>/<topic>` with the settings of src/transport.rs (either side may create
    it; opening fails if the existing service has another payload type or settings)."""
    return (
        node.service_builder(iox2.ServiceName.new(f"{prefix}/{topic}"))
        .publish_subscribe(payload)
        .enable_safe_overflow(True)
        .history_size(1)
        .subscriber_max_buffer_size(2)
        .subscriber_max_borrowed_samples(2)
        .max_publishers(2)
        .max_subscribers(8)
        .max_nodes(16)
        .open_or_create()
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prefix", default="active-pose", help="[transport] prefix")
    ap.add_argument("--count", type=int, default=100, help="observations to publish")
    ap.add_argument("--rate", type=float, default=10.0, help="Hz (wall clock)")
    ap.add_argument("--camera-index", type=int, default=FREE_CAMERA)
    ap.add_argument("--time-scale", type=float, default=1.0)
    ap.add_argument("--invalid-every", type=int, default=0, help="0: none invalid")
    ap.add_argument("--expect-size", type=int, help="fail unless sizeof(Observation) is this")
    ap.add_argument("--require-echo", type=float, default=0.0, metavar="FRACTION",
                    help="fail unless the controller's StageTimings named at least this "
                         "fraction of the valid observations (a StageTimings sample can be "
                         "overwritten unread if this process is descheduled for 20 ms)")
    ap.add_argument("--timeout", type=float, default=30.0,
                    help="s to wait for the controller's loop")
    args = ap.parse_args()

    size, align = ctypes.sizeof(Observation), ctypes.alignment(Observation)
    print(f"python_perception: Observation is {size} bytes, alignment {align}", file=sys.stderr)
    if args.expect_size is not None and size != args.expect_size:
        print(f"python_perception: sizeof(Observation) {size} != Rust {args.expect_size}",
              file=sys.stderr)
        return 1

    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    node = (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new(f"{args.prefix}/python-perception"))
        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        .create(iox2.ServiceType.Ipc)
    )
    publisher = service(node, args.prefix, "observation", Observation).publisher_builder().create()
    # The event beside the observations (iceoryx2's default settings): wakes the loop.
    frame_sent = (
        node.service_builder(iox2.ServiceName.new(f"{args.prefix}/observation"))
        .event()
        .open_or_create()
        .notifier_builder()
        .create()
    )
    timings = service(node, args.prefix, "stage_timings", StageTimings).subscriber_builder().create()

    def poll_timings():
        """Capture times the controller's cycles report having used, since last call."""
        used = []
        while True:
            sample = timings.receive()
            if sample is None:
                return used
            used.append(sample.payload().contents.observation_capture_ns)
            sample.delete()

    deadline = time.monotonic() + args.timeout
    cycles_seen = 0
    while cycles_seen == 0:
        if time.monotonic() > deadline:
            print(f"python_perception: no StageTimings on {args.prefix}/stage_timings within "
                  f"{args.timeout} s: is the controller running with this prefix?",
                  file=sys.stderr)
            return 1
        cycles_seen += len(poll_timings())
        time.sleep(0.005)

    period = 1.0 / args.rate
    pending = set()  # capture times of valid observations not yet reported used
    echoed = invalid = 0

    def collect(until, early=False):
        """Matches reported capture times until `until` (or, `early`, none is pending)."""
        nonlocal echoed
        while True:
            for c in poll_timings():
                if c in pending:
                    pending.discard(c)
                    echoed += 1
            if time.monotonic() >= until or (early and not pending):
                return
            time.sleep(0.0005)

    next_t = time.monotonic()
    for seq in range(args.count):
        sample = publisher.loan_uninit()
        ctypes.memset(sample.payload_ptr, 0, size)
        bad = args.invalid_every > 0 and seq % args.invalid_every == args.invalid_every - 1
        invalid += bad
        obs = sample.payload().contents
        fill(obs, seq, args.camera_index, args.time_scale, bad)
        if not bad:
            pending.add(obs.capture_ns)
        sample.assume_init().send()
        frame_sent.notify()
        next_t += period
        collect(next_t)
    # The last ones: give the controller a second to report them.
    collect(time.monotonic() + 1.0, early=True)
    report = {"published": args.count, "invalid": invalid, "echoed": echoed,
              "not_echoed": len(pending), "size": size, "alignment": align,
              "service": f"{args.prefix}/observation"}
    print(json.dumps(report))
    valid = args.count - invalid
    if echoed < args.require_echo * valid:
        print(f"python_perception: only {echoed} of {valid} valid observations seen taken in "
              f"(no StageTimings named the capture time of {len(pending)})", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
