"""The paper scenario (Ren et al. 2024, Section 5 / Table 2) as a mission script over MAVLink.

The autopilot boots with the paper's gains; this script sends it the paper's boundaries and
desired trajectory (HELI_BOUNDARY / HELI_TRAJECTORY, each acknowledged), arms, switches to
mode trajectory, then reports once per 10 simulated seconds until --duration:

    heli-autopilot --run-id demo --listen tcp/127.0.0.1:7447 --scenario paper
    python examples/paper_scenario.py --connect zenoh:demo@tcp/127.0.0.1:7447 --duration 60
    heli-sim --run-id demo --connect tcp/127.0.0.1:7447 --scenario paper --duration 60
"""

import argparse

from gcs import Vehicle

BOUNDS = {  # Table 2 (angles in degrees, as in the scenario file)
    "X": ("3 + 0.6*cos(0.02*t) - 1*sin(0.2*t)", "14 + 1*sin(0.1*t)"),
    "Y": ("-7 + 1*sin(0.06*t)", "9 - 1.2*cos(0.1*t)"),
    "Z": ("-22 + 1*cos(0.7*t)", "-2"),
    "phi": ("-11.5 - 5.7*cos(0.06*t)", "11.5 + 1.15*sin(0.1*t)"),
    "theta": ("-17.2", "11.46 - 1.15*cos(0.08*t + 0.2)"),
    "psi": ("-17.2", "17.2"),
}
TRAJECTORY = {
    "X": "8 + 3*cos(0.1*t + 0.1) + 4*sin(0.2*t + 0.8)",
    "Y": "4*cos(0.01*t + 1) + 8*sin(0.06*t)",
    "Z": "-12 - 10*cos(0.1*t + 2) - 2*sin(0.05*t)",
    "psi": "0",
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", default="zenoh:demo@tcp/127.0.0.1:7447")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds to watch")
    a = ap.parse_args()
    with Vehicle.connect(a.connect, extra=("HELI_CTRL_POS",)) as v:
        v.wait_heartbeat(timeout_sim=60)
        for axis, (lower, upper) in BOUNDS.items():
            v.boundaries.set(axis, lower=lower, upper=upper)
        for axis, signal in TRAJECTORY.items():
            v.trajectory.set(axis, signal)
        v.action.arm()
        v.action.set_mode("trajectory")
        print("paper scenario loaded: armed, mode trajectory; waiting for the simulator", flush=True)
        v.wait_until(lambda x: x.time() is not None, timeout_sim=600, what="the simulator's clock")
        worst = 0.0
        next_report = 10.0
        while v.time() < a.duration:
            v.pump()
            ctrl = v.telemetry.controller()
            if ctrl is not None and v.time() > 10.0:  # tracking error after the paper's 10 s settling
                pos = v.telemetry.position()
                worst = max(worst, *(abs(p - r) for p, r in zip(pos, ctrl.pos_r, strict=True)))
            if v.time() >= next_report:
                print(v.telemetry.status_line(), flush=True)
                next_report += 10.0
        print(f"max position error after 10 s: {worst:.3f} m", flush=True)


if __name__ == "__main__":
    main()
