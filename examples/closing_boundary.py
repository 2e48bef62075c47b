"""A boundary that closes in mid-flight: the SPA keeps the helicopter inside as it shrinks.

The vehicle flies back and forth along X (a trajectory X = 8 sin(0.3 t)); 5 s later the X
boundary closes from +-50 m to a corridor that keeps narrowing, -3 - 2 cos(0.05 t) .. 3 + 2 cos(0.05 t).
The script prints X and the bounds in force once per simulated second, and at the end how far
outside the new boundary the vehicle ever was after the DSC settling (3 s after activation).

    heli-sitl run --scenario hover --udp udpin:127.0.0.1:14550
    python examples/closing_boundary.py --connect udpout:127.0.0.1:14550
"""

import argparse

from gcs import Vehicle


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", default="udpout:127.0.0.1:14550")
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds after the switch")
    a = ap.parse_args()
    with Vehicle.connect(a.connect) as v:
        v.wait_heartbeat(timeout_sim=60)
        v.wait_until(lambda x: x.time() is not None, timeout_sim=60, what="the simulator's clock")
        v.trajectory.set("X", "8*sin(0.3*t)")
        v.action.arm()
        v.action.set_mode("trajectory")
        at = v.time() + 5.0
        lower, upper = "-3 - 2*cos(0.05*t)", "3 + 2*cos(0.05*t)"
        v.boundaries.set("X", lower=lower, upper=upper, at=at)
        print(f"X boundary closes at t={at:.1f} s: {lower} .. {upper}", flush=True)
        worst, next_line = 0.0, v.time()
        while v.time() < at + a.duration:
            v.pump()
            t, x = v.time(), v.telemetry.position()[0]
            if t >= at:
                lo, up = v.boundaries.get("X")["X"] if t >= next_line else (None, None)
                if lo is not None:
                    print(f"t={t:6.1f}s X={x:6.2f}  bounds {lo(t):6.2f} .. {up(t):6.2f}", flush=True)
                    if t >= at + 3.0:
                        worst = max(worst, lo(t) - x, x - up(t))
                    next_line = t + 1.0
            elif t >= next_line:
                print(f"t={t:6.1f}s X={x:6.2f}  bounds -50 .. 50", flush=True)
                next_line = t + 1.0
        verdict = "inside the whole time" if worst <= 0 else f"outside by up to {worst:.2f} m"
        print(f"after activation + 3 s: {verdict}", flush=True)
        v.trajectory.set("X", "0")
        v.boundaries.set("X", lower="-50", upper="50")


if __name__ == "__main__":
    main()
