"""A fleet in one world: the scenario's ``[[fleet.vehicle]]`` tables, the default pattern, the seed rule.

A scenario flies one vehicle unless ``heli-sitl run --vehicles N`` or its tables say more. The tables are
``[[fleet.vehicle]]``, not ``[[vehicle]]``: ``[vehicle]`` is already the plant's parameters (Table 1 of the
paper) and TOML cannot make one name both a table and an array of tables. Every vehicle flies the same plant
and controller; each table says::

    [fleet]
    spacing = [0.0, 5.0, 0.0]   # m (optional): the default offset of the i-th vehicle is (i - 1) * spacing

    [[fleet.vehicle]]
    sysid = 2                   # its MAVLink system id, 1..250, unique (required)
    offset = [0.0, 5.0, 0.0]    # m, NED (optional, default: the pattern's (i - 1) * spacing)
    seed = 7                    # its noise seed (optional, default: the seed rule below)

The offset moves the vehicle's whole scenario: its initial position, its trajectory's X, Y, Z and its position
bounds, so the vehicles fly the same pattern side by side (5 m apart east by default) and never share a point.
Without tables, ``--vehicles N`` is the pattern: system ids 1..N, offsets (i - 1) * spacing.

The seed rule: vehicle ``sysid`` draws its noise from ``seed + sysid - 1`` (``seed``: the run's, ``--seed`` or
``[run] seed``) unless its table gives one. A solo run of that vehicle (``heli-sim --sysid K --seed
seed + K - 1``, or one table with that sysid) flies the same plant through the same noise, bit for bit: the
equality of a world's vehicle and its solo run (tests/test_world.py) rests on it.
"""

from __future__ import annotations

import dataclasses
import math

from .signals import SignalError

MAX_FLEET = 64  # vehicles in one world (a sanity bound: each is an autopilot process)
MAX_SYSID = 250  # 251..255 are ground stations' by convention (the launcher speaks as 255)
MAX_OFFSET_M = 1000.0  # beyond it the simulator counts a vehicle lost (simulator.dynamics.lost)
DEFAULT_SPACING = (0.0, 5.0, 0.0)  # m: one pattern offset per vehicle, 5 m east
VEHICLE_KEYS = {"sysid", "offset", "seed"}
POSITION_AXES = ("X", "Y", "Z")


@dataclasses.dataclass(frozen=True)
class VehicleSpec:
    """One vehicle of a fleet: its system id, its offset (m, NED) and its seed (None: the seed rule)."""

    sysid: int
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: int | None = None


def read_fleet(reader, table: dict) -> tuple[list[VehicleSpec], tuple[float, float, float]]:
    """The ``[fleet]`` table (already checked for unknown keys) into (vehicles, spacing); ``reader`` is the
    scenario's reader (its ``fail`` names the file and the key)."""
    spacing = tuple(reader.vector(table, "fleet", "spacing", list(DEFAULT_SPACING)))
    for v in spacing:
        reader.within("fleet.spacing", v, (-MAX_OFFSET_M, MAX_OFFSET_M))
    rows = table.get("vehicle", [])
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        reader.fail("fleet.vehicle", "must be an array of tables ([[fleet.vehicle]])")
    if len(rows) > MAX_FLEET:
        reader.fail("fleet.vehicle", f"at most {MAX_FLEET} vehicles, got {len(rows)}")
    specs, seen = [], set()
    for i, row in enumerate(rows):
        key = f"fleet.vehicle[{i}]"
        unknown = set(row) - VEHICLE_KEYS
        if unknown:
            reader.fail(f"{key}.{sorted(unknown)[0]}", f"unknown key (allowed: {', '.join(sorted(VEHICLE_KEYS))})")
        sysid = row.get("sysid")
        if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= MAX_SYSID:
            reader.fail(f"{key}.sysid", f"must be an integer system id in [1, {MAX_SYSID}], got {sysid!r}")
        if sysid in seen:
            reader.fail(f"{key}.sysid", f"system id {sysid} is given twice")
        seen.add(sysid)
        default = [i * s for s in spacing]
        offset = tuple(reader.vector(row, key, "offset", default))
        for v in offset:
            reader.within(f"{key}.offset", v, (-MAX_OFFSET_M, MAX_OFFSET_M))
        seed = row.get("seed")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63):
            reader.fail(f"{key}.seed", f"must be an integer in [0, 2^63 - 1], got {seed!r}")
        specs.append(VehicleSpec(sysid, offset, seed))
    return specs, spacing


def fleet_of(sc, vehicles: int | None = None) -> list[VehicleSpec]:
    """The vehicles a run flies: the scenario's tables, or the default pattern of ``vehicles`` (None: 1).
    ValueError when ``vehicles`` contradicts the tables or is out of range."""
    if vehicles is not None and not 1 <= vehicles <= MAX_FLEET:
        raise ValueError(f"--vehicles: a fleet of 1..{MAX_FLEET} vehicles, got {vehicles}")
    if sc.fleet:
        if vehicles is not None and vehicles != len(sc.fleet):
            raise ValueError(f"--vehicles {vehicles}, but the scenario {sc.source} has {len(sc.fleet)} "
                             f"[[fleet.vehicle]] tables: give {len(sc.fleet)} or leave --vehicles out")  # fmt: skip
        return list(sc.fleet)
    spacing = getattr(sc, "fleet_spacing", DEFAULT_SPACING)
    return [VehicleSpec(i + 1, tuple(i * s for s in spacing)) for i in range(vehicles or 1)]


def vehicle_seed(run_seed: int, spec: VehicleSpec) -> int:
    """The seed rule (module doc): the table's seed, else ``run_seed + sysid - 1``."""
    if spec.seed is not None:
        return spec.seed
    seed = run_seed + spec.sysid - 1
    if seed >= 2**63:
        raise ValueError(f"the seed of vehicle {spec.sysid} ({run_seed} + {spec.sysid - 1}) is beyond 2^63 - 1")
    return seed


def is_plain(specs: list[VehicleSpec]) -> bool:
    """One vehicle, system id 1, no offset: today's single-vehicle run, its paths unchanged."""
    return len(specs) == 1 and specs[0].sysid == 1 and not any(specs[0].offset)


def for_vehicle(sc, spec: VehicleSpec):
    """``sc`` moved by the vehicle's offset: the initial position, the trajectory's X, Y, Z and the position
    bounds (the same ScenarioData when the offset is zero). ValueError when a moved signal leaves its limits."""
    if not any(spec.offset):
        return sc
    x0 = sc.x0.copy()
    x0[0:3] += spec.offset
    if not all(math.isfinite(v) for v in x0[0:3]):
        raise ValueError(f"vehicle {spec.sysid}: its offset moves the initial position out of range")
    try:
        trajectory = dict(sc.trajectory)
        lower, upper = dict(sc.lower), dict(sc.upper)
        for axis, d in zip(POSITION_AXES, spec.offset, strict=True):
            trajectory[axis] = dataclasses.replace(sc.trajectory[axis], c=sc.trajectory[axis].c + d)
            lower[axis] = dataclasses.replace(sc.lower[axis], c=sc.lower[axis].c + d)
            upper[axis] = dataclasses.replace(sc.upper[axis], c=sc.upper[axis].c + d)
    except SignalError as exc:
        raise ValueError(f"vehicle {spec.sysid}: offset {list(spec.offset)}: {exc}") from None
    return dataclasses.replace(sc, x0=x0, trajectory=trajectory, lower=lower, upper=upper)
