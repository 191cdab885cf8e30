"""The PyPI `ruckig` (Ruckig's own C++ library) solving the trajectories our motion stage
planned with rsruckig.

Input: a JSON file written by tests/python_peers.rs (`ruckig_cases.json`): for every
case the exact rsruckig input of a re-plan (current state, target, kinematic and
position limits), the duration rsruckig found and positions it reached at later
instants. This script solves each case with `ruckig.Ruckig.calculate` and compares.

Exit status 0 when every duration agrees within --duration-tol and every sampled
position within --position-tol; 1 otherwise, naming the cases that differ. The last line
on stdout is a JSON summary.
"""

import argparse
import json
import math
import sys

import ruckig


def wrap(a):
    """Wraps an angle (rad) to (-pi, pi]."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


def solve(case):
    """Ruckig's trajectory for one case (raises on a failed calculation)."""
    inp = ruckig.InputParameter(2)
    inp.current_position = case["current_position"]
    inp.current_velocity = case["current_velocity"]
    inp.current_acceleration = case["current_acceleration"]
    inp.target_position = case["target_position"]
    inp.target_velocity = [0.0, 0.0]
    inp.target_acceleration = [0.0, 0.0]
    inp.max_velocity = case["max_velocity"]
    inp.max_acceleration = case["max_acceleration"]
    inp.max_jerk = case["max_jerk"]
    # JSON cannot carry infinities: null is an unbounded side (the azimuth axis).
    inf = lambda v, s: s * math.inf if v is None else v  # noqa: E731
    if case.get("min_position") is not None:
        inp.min_position = [inf(v, -1.0) for v in case["min_position"]]
        inp.max_position = [inf(v, 1.0) for v in case["max_position"]]
    otg = ruckig.Ruckig(2)
    traj = ruckig.Trajectory(2)
    result = otg.calculate(inp, traj)
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise RuntimeError(f"ruckig.calculate returned {result}")
    return traj


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", help="JSON file of cases from tests/python_peers.rs")
    ap.add_argument("--duration-tol", type=float, default=1e-9)
    ap.add_argument("--position-tol", type=float, default=1e-9)
    args = ap.parse_args()
    with open(args.cases) as f:
        cases = json.load(f)["cases"]
    assert len(cases) >= 100, f"only {len(cases)} cases in {args.cases}"
    failures = []
    worst_duration = 0.0
    worst_position = 0.0
    samples = 0
    for i, case in enumerate(cases):
        try:
            traj = solve(case)
        except RuntimeError as e:
            failures.append(f"case {i}: {e}")
            continue
        d = abs(traj.duration - case["duration_s"])
        worst_duration = max(worst_duration, d)
        if not d <= args.duration_tol:
            failures.append(
                f"case {i}: duration ruckig {traj.duration!r} s, rsruckig "
                f"{case['duration_s']!r} s (|diff| {d:.3e} s)"
            )
        for t, (az, el) in case["samples"]:
            p, _, _ = traj.at_time(t)
            samples += 1
            # The planner reports the azimuth wrapped and the elevation clamped into the
            # range (it removes rsruckig's ~1e-8 excursions), so compare the same way.
            el_ref = p[1]
            if case.get("min_position") is not None:
                el_ref = min(max(el_ref, case["min_position"][1]), case["max_position"][1])
            e = max(abs(wrap(p[0] - az)), abs(el_ref - el))
            worst_position = max(worst_position, e)
            if not e <= args.position_tol:
                failures.append(
                    f"case {i}: at t = {t} s ruckig ({p[0]!r}, {p[1]!r}) rsruckig "
                    f"({az!r}, {el!r}) (|diff| {e:.3e} rad)"
                )
    for f in failures[:20]:
        print(f, file=sys.stderr)
    print(
        json.dumps(
            {
                "ruckig_version": getattr(ruckig, "__version__", "unknown"),
                "cases": len(cases),
                "samples": samples,
                "failures": len(failures),
                "worst_duration_diff_s": worst_duration,
                "worst_position_diff_rad": worst_position,
            }
        )
    )
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
