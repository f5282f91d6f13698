#!/usr/bin/env python3
"""Runs CommonRoad's single-track model (PyPI commonroad-vehicle-models==3.0.2,
`vehicle_dynamics_st`) on one of our open-loop manoeuvres and compares the
two trajectories.

    drivetune sim manoeuvre step-steer > run.json
    python3 scripts/commonroad_compare.py run.json

The reference gets our car's parameters mapped onto its parameter set (mass,
yaw inertia, axle distances, friction; its tyre stiffness per unit of load
and friction, C_S = -p_ky1 / p_dy1, is one number for both axles: the mean of
our two axles' normalised stiffness, or exactly ours with
`sim manoeuvre --equal-axle-stiffness`), a centre-of-gravity height of zero
(our model has no load transfer) and wide steering and acceleration
constraints, and the road-wheel angle our actuators delivered (as a steering
velocity per sample), so actuator lag and delay are not part of the
comparison. Its longitudinal input is the rate of change of the speed along
the path; it has no cornering resistance (the front tyre's lateral force
has no component against the motion), so in the steering manoeuvres it gets
our run's own speed change, and the lateral dynamics are compared at the same
speed; in straight braking it gets the deceleration our brakes delivered, and
the speed and distance are compared. It is integrated with RK4 at the sample
interval, in sub-steps of 1 ms.

Prints one JSON object: each model's peak lateral acceleration and yaw rate,
the differences in %, the RMS lateral-acceleration difference as a share of
the peak, and the end positions.
"""

import json
import math
import sys
from types import SimpleNamespace

from vehiclemodels.vehicle_dynamics_st import vehicle_dynamics_st

G = 9.81


def reference_parameters(p):
    mu = p["friction"]
    cs_front = p["cornering_stiffness_front"] / (mu * p["load_front_n"])
    cs_rear = p["cornering_stiffness_rear"] / (mu * p["load_rear_n"])
    cs = 0.5 * (cs_front + cs_rear)
    return SimpleNamespace(
        a=p["cg_to_front_m"],
        b=p["cg_to_rear_m"],
        h_s=0.0,
        m=p["mass_kg"],
        I_z=p["yaw_inertia_kgm2"],
        tire=SimpleNamespace(p_dy1=mu, p_ky1=-cs * mu),
        steering=SimpleNamespace(min=-1.0, max=1.0, v_min=-10.0, v_max=10.0),
        longitudinal=SimpleNamespace(v_min=-50.0, v_max=100.0, v_switch=100.0, a_max=20.0),
    ), cs_front, cs_rear


def rk4(x, u, p, h):
    def f(s):
        return vehicle_dynamics_st(s, u, p)

    k1 = f(x)
    k2 = f([a + 0.5 * h * b for a, b in zip(x, k1)])
    k3 = f([a + 0.5 * h * b for a, b in zip(x, k2)])
    k4 = f([a + h * b for a, b in zip(x, k3)])
    return [a + h / 6.0 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]


def simulate(run):
    p, cs_front, cs_rear = reference_parameters(run["params"])
    s = run["samples"]
    first = s[0]
    v0 = math.hypot(first["vx"], first["vy"])
    # x, y, road-wheel angle, speed, heading, yaw rate, slip angle at the CoG
    x = [first["x"], first["y"], first["steer"], v0, first["psi"], first["r"],
         math.atan2(first["vy"], first["vx"]) if v0 > 0 else 0.0]
    out = [list(x)]
    speed = [math.hypot(x["vx"], x["vy"]) for x in s]
    for k in range(len(s) - 1):
        dt = s[k + 1]["t"] - s[k]["t"]
        if run["manoeuvre"] == "braking":
            along = s[k]["accel"]
        else:
            along = (speed[k + 1] - speed[k]) / dt
        u = [(s[k + 1]["steer"] - s[k]["steer"]) / dt, along]
        n = max(1, round(dt / 0.001))
        for _ in range(n):
            x = rk4(x, u, p, dt / n)
        out.append(list(x))
    return out, cs_front, cs_rear


def lateral_acceleration(states, times):
    """Body-frame lateral acceleration, d(v sin beta)/dt + yaw rate * v cos beta,
    as our model defines it (central differences)."""
    vy = [st[3] * math.sin(st[6]) for st in states]
    ay = []
    for k in range(len(states)):
        a, b = max(k - 1, 0), min(k + 1, len(states) - 1)
        dvy = (vy[b] - vy[a]) / (times[b] - times[a])
        ay.append(dvy + states[k][5] * states[k][3] * math.cos(states[k][6]))
    return ay


def main():
    run = json.load(open(sys.argv[1]) if len(sys.argv) > 1 else sys.stdin)
    ref, cs_front, cs_rear = simulate(run)
    s = run["samples"]
    times = [x["t"] for x in s]
    ours_ay = [x["ay"] for x in s]
    ref_ay = lateral_acceleration(ref, times)
    ours_r = [x["r"] for x in s]
    ref_r = [x[5] for x in ref]

    def peak(v):
        return max(abs(a) for a in v)

    def pct(a, b):
        return 100.0 * (a - b) / b if b != 0 else 0.0

    rms = math.sqrt(sum((a - b) ** 2 for a, b in zip(ours_ay, ref_ay)) / len(s))
    end = s[-1]
    ours_v = math.hypot(end["vx"], end["vy"])
    print(json.dumps({
        "manoeuvre": run["manoeuvre"],
        "equal_axle_stiffness": run["equal_axle_stiffness"],
        "normalised_stiffness": {"front": cs_front, "rear": cs_rear},
        "peak_ay": {"ours": peak(ours_ay), "commonroad": peak(ref_ay),
                    "difference_pct": pct(peak(ours_ay), peak(ref_ay))},
        "final_ay": {"ours": ours_ay[-1], "commonroad": ref_ay[-1],
                     "difference_pct": pct(ours_ay[-1], ref_ay[-1])},
        "peak_yaw_rate": {"ours": peak(ours_r), "commonroad": peak(ref_r),
                          "difference_pct": pct(peak(ours_r), peak(ref_r))},
        "rms_ay_difference_pct_of_peak": 100.0 * rms / max(peak(ref_ay), 1e-9),
        "end": {"ours": {"x": end["x"], "y": end["y"], "speed": ours_v},
                "commonroad": {"x": ref[-1][0], "y": ref[-1][1], "speed": ref[-1][3]}},
    }))


if __name__ == "__main__":
    sys.exit(main())
