"""The trajectory contract: one row per vehicle per simulation step.

This module is the single definition of what a submitted run looks like. Simulators write it
(``sim``), readers map other formats onto it (``wavebench.pipeline.readers``), the SQL in ``sql/`` reads it,
and ``docs/trajectory-format.md`` documents it for people writing their own simulator.

Column names follow the predecessor's pipeline (``time_step``, ``lane_id``); its emission-CSV
names (``time``, ``lane_number``) are accepted as aliases on input.
"""

from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa

#: Bumper-to-bumper gap the predecessor wrote when a vehicle had no leader [m]. On input it is
#: read as "no leader" (null headway); our own files write null.
NO_LEADER_HEADWAY_M = 1000.0

#: Time stamps are rounded to this many decimals (0.01 s), as in the predecessor's files.
TIME_DECIMALS = 2


@dataclass(frozen=True)
class Column:
    """One column of the contract.

    Attributes:
        name: column name in our files.
        type: Arrow type.
        unit: SI unit, or "" for identifiers and flags.
        required: a submission without it is rejected; optional columns are derived when absent.
        doc: one-line meaning.
        aliases: other names accepted on input (the predecessor's emission CSV).
    """

    name: str
    type: pa.DataType
    unit: str
    required: bool
    doc: str
    aliases: tuple[str, ...] = ()


COLUMNS: tuple[Column, ...] = (
    Column("time_step", pa.float64(), "s", True, "time since the start of the run, warm-up included", ("time",)),
    Column("id", pa.string(), "", True, "vehicle id, unique within the run"),
    Column("x", pa.float64(), "m", True, "position along the road's reference line (arc length on a ring)"),
    Column("y", pa.float64(), "m", False, "lateral position in network coordinates; 0 when absent"),
    Column("speed", pa.float64(), "m/s", True, "speed, >= 0"),
    Column("headway", pa.float64(), "m", False, "bumper-to-bumper gap to the leader; null when there is none"),
    Column("leader_id", pa.string(), "", False, "id of the vehicle ahead in the same lane; null when none"),
    Column("follower_id", pa.string(), "", False, "id of the vehicle behind in the same lane; null when none"),
    Column("leader_rel_speed", pa.float64(), "m/s", False, "leader speed minus own speed; null without a leader"),
    Column("target_accel_with_noise_with_failsafe", pa.float64(), "m/s^2", False,
           "controller command after noise and fail-safe (what was applied); null if not commanded"),
    Column("target_accel_no_noise_no_failsafe", pa.float64(), "m/s^2", False,
           "raw controller command; null if not commanded"),
    Column("target_accel_with_noise_no_failsafe", pa.float64(), "m/s^2", False,
           "controller command with noise, before the fail-safe; null if not commanded"),
    Column("target_accel_no_noise_with_failsafe", pa.float64(), "m/s^2", False,
           "controller command without noise, after the fail-safe; null if not commanded"),
    Column("realized_accel", pa.float64(), "m/s^2", False,
           "(speed - previous speed) / step; derived from speed when absent"),
    Column("road_grade", pa.float64(), "", False, "road slope, dimensionless; 0 when absent"),
    Column("edge_id", pa.string(), "", False, "road segment id; empty string when absent"),
    Column("lane_id", pa.int32(), "", False, "lane index, 0 = rightmost; 0 when absent", ("lane_number",)),
    Column("distance", pa.float64(), "m", False, "odometer since insertion; derived from x when absent"),
    Column("relative_position", pa.float64(), "m", False, "position along the current edge; x when absent"),
    Column("vehicle_type", pa.string(), "", False,
           "'human', 'av' (a controlled vehicle) or 'truck'; from the id prefix when absent"),
    Column("source_id", pa.string(), "", False, "the submission this row came from; set on upload"),
    Column("run_id", pa.string(), "", False, "the rollout inside the submission; set on upload"),
)

SCHEMA = pa.schema([pa.field(c.name, c.type, nullable=True) for c in COLUMNS])
BY_NAME: dict[str, Column] = {c.name: c for c in COLUMNS}
REQUIRED: tuple[str, ...] = tuple(c.name for c in COLUMNS if c.required)
ALIASES: dict[str, str] = {alias: c.name for c in COLUMNS for alias in c.aliases}

#: Prefixes of vehicle ids that tell the vehicle type, as in the predecessor's ids
#: (``human_12``, ``av_3``, ``truck.7``).
TYPE_PREFIXES: dict[str, str] = {"human": "human", "av": "av", "cav": "av", "rl": "av", "truck": "truck"}

#: Command columns in the order the energy models prefer them for the denoised acceleration
#: (reference: "noise effects are properly filtered out when feeding accelerations into the
#: energy models"): fail-safe but noise-free command, then the raw command, then the realised one.
DENOISED_ACCEL_PREFERENCE: tuple[str, ...] = (
    "target_accel_no_noise_with_failsafe",
    "target_accel_no_noise_no_failsafe",
    "realized_accel",
)


def vehicle_type_from_id(vehicle_id: str) -> str:
    """Vehicle type from an id's prefix before the first ``_`` or ``.`` ("human" if unknown)."""
    head = vehicle_id.replace(".", "_", 1).split("_", 1)[0].lower()
    return TYPE_PREFIXES.get(head, "human")
