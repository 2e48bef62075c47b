"""A lawn-mower survey inside a box, flown as a waypoint mission (the mission protocol).

The script narrows the X and Y boundaries to a 30 m box, uploads a survey of parallel legs
(NAV_WAYPOINT, DO_CHANGE_SPEED, a final NAV_LAND) and flies it in mode mission, printing each
MISSION_ITEM_REACHED. Against the hover scenario with its UDP bridge:

    heli-sitl run --scenario hover --udp udpin:127.0.0.1:14550
    python examples/survey_box.py --connect udpout:127.0.0.1:14550
"""

import argparse

from gcs import MissionItem, Vehicle


def survey(half_width: float, spacing: float, altitude: float) -> list[MissionItem]:
    items = [MissionItem.speed(3.0)]
    y, row = -half_width, 0
    while y <= half_width + 1e-9:
        xs = (-half_width, half_width) if row % 2 == 0 else (half_width, -half_width)
        for x in xs:
            items.append(MissionItem.waypoint(x, y, -altitude, radius=0.5))
        y, row = y + spacing, row + 1
    items.append(MissionItem.waypoint(0, 0, -altitude, hold=2.0))
    items.append(MissionItem.land(0, 0))  # down to the ground or as low as the Z boundary allows
    return items


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", default="udpout:127.0.0.1:14550")
    ap.add_argument("--half-width", type=float, default=8.0, help="m; the survey covers +-this in X and Y")
    ap.add_argument("--spacing", type=float, default=8.0, help="m between legs")
    a = ap.parse_args()
    with Vehicle.connect(a.connect) as v:
        v.wait_heartbeat(timeout_sim=60)
        for axis in ("X", "Y"):
            v.boundaries.set(axis, lower="-15", upper="15")  # the box; the SPA keeps 3 m inside it
        items = survey(a.half_width, a.spacing, 10.0)
        v.mission.upload(items)
        print(f"survey of {len(items)} items uploaded", flush=True)
        v.action.arm()
        v.action.set_mode("mission")
        start, reported = v.time() or 0.0, 0
        while True:
            v.pump()
            for seq in v.reached[reported:]:
                x, y, z = v.telemetry.position()
                print(
                    f"t={v.time() - start:6.1f}s reached {seq:2d} ({items[seq].describe()}) "
                    f"at ({x:.1f}, {y:.1f}, {z:.1f})",
                    flush=True,
                )
            reported = len(v.reached)
            progress = v.mission.progress()
            if progress is not None and progress[2] == 5:  # MISSION_STATE_COMPLETE
                break
            v.wait_until(lambda x: True, timeout_sim=1.0)
        print("survey complete:", v.telemetry.status_line(), flush=True)
        for axis in ("X", "Y"):
            v.boundaries.set(axis, lower="-50", upper="50")


if __name__ == "__main__":
    main()
