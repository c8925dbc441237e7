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

#: Declared precisions (``Column.decimals``): positions and distances to 1 mm, speeds to
#: 1 mm/s, accelerations to 0.1 mm/s^2, the road grade to 1e-6 (0.0001 %), times to 0.01 s.
POSITION_DECIMALS = 3  # [m] -> 1 mm
SPEED_DECIMALS = 3  # [m/s] -> 1 mm/s
ACCEL_DECIMALS = 4  # [m/s^2] -> 0.1 mm/s^2
GRADE_DECIMALS = 6  # [-] -> 1e-6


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
        decimals: declared precision of a float column: values are exact to ``10**-decimals``
            in ``unit`` (3 for a metre column: 1 mm). The compact form
            (``wavebench.core.compact``) stores them as integers of that step; None for
            identifiers, flags and integer columns, which are stored as they are.
    """

    name: str
    type: pa.DataType
    unit: str
    required: bool
    doc: str
    aliases: tuple[str, ...] = ()
    decimals: int | None = None

    @property
    def precision(self) -> float | None:
        """Declared precision in ``unit`` (``10**-decimals``), or None for a column kept as it is."""
        return None if self.decimals is None else 10.0 ** -self.decimals


COLUMNS: tuple[Column, ...] = (
    Column("time_step", pa.float64(), "s", True, "time since the start of the run, warm-up included", ("time",),
           decimals=TIME_DECIMALS),
    Column("id", pa.string(), "", True, "vehicle id, unique within the run"),
    Column("x", pa.float64(), "m", True, "position along the road's reference line (arc length on a ring)",
           decimals=POSITION_DECIMALS),
    Column("y", pa.float64(), "m", False, "lateral position in network coordinates; 0 when absent",
           decimals=POSITION_DECIMALS),
    Column("speed", pa.float64(), "m/s", True, "speed, >= 0", decimals=SPEED_DECIMALS),
    Column("headway", pa.float64(), "m", False, "bumper-to-bumper gap to the leader; null when there is none",
           decimals=POSITION_DECIMALS),
    Column("leader_id", pa.string(), "", False, "id of the vehicle ahead in the same lane; null when none"),
    Column("follower_id", pa.string(), "", False, "id of the vehicle behind in the same lane; null when none"),
    Column("leader_rel_speed", pa.float64(), "m/s", False, "leader speed minus own speed; null without a leader",
           decimals=SPEED_DECIMALS),
    Column("target_accel_with_noise_with_failsafe", pa.float64(), "m/s^2", False,
           "controller command after noise and fail-safe (what was applied); null if not commanded",
           decimals=ACCEL_DECIMALS),
    Column("target_accel_no_noise_no_failsafe", pa.float64(), "m/s^2", False,
           "raw controller command; null if not commanded", decimals=ACCEL_DECIMALS),
    Column("target_accel_with_noise_no_failsafe", pa.float64(), "m/s^2", False,
           "controller command with noise, before the fail-safe; null if not commanded", decimals=ACCEL_DECIMALS),
    Column("target_accel_no_noise_with_failsafe", pa.float64(), "m/s^2", False,
           "controller command without noise, after the fail-safe; null if not commanded", decimals=ACCEL_DECIMALS),
    Column("realized_accel", pa.float64(), "m/s^2", False,
           "(speed - previous speed) / step; derived from speed when absent", decimals=ACCEL_DECIMALS),
    Column("road_grade", pa.float64(), "", False, "road slope, dimensionless; 0 when absent",
           decimals=GRADE_DECIMALS),
    Column("edge_id", pa.string(), "", False, "road segment id; empty string when absent"),
    Column("lane_id", pa.int32(), "", False, "lane index, 0 = rightmost; 0 when absent", ("lane_number",)),
    Column("distance", pa.float64(), "m", False, "odometer since insertion; derived from x when absent",
           decimals=POSITION_DECIMALS),
    Column("relative_position", pa.float64(), "m", False, "position along the current edge; x when absent",
           decimals=POSITION_DECIMALS),
    Column("vehicle_type", pa.string(), "", False,
           "'human', 'av' (a controlled vehicle) or 'truck'; from the id prefix when absent"),
    Column("source_id", pa.string(), "", False, "the submission this row came from; set on upload"),
    Column("run_id", pa.string(), "", False, "the rollout inside the submission; set on upload"),
)

SCHEMA = pa.schema([pa.field(c.name, c.type, nullable=True) for c in COLUMNS])
BY_NAME: dict[str, Column] = {c.name: c for c in COLUMNS}
REQUIRED: tuple[str, ...] = tuple(c.name for c in COLUMNS if c.required)
ALIASES: dict[str, str] = {alias: c.name for c in COLUMNS for alias in c.aliases}
#: Declared decimals of the float columns (``Column.decimals``); every float column has one.
DECIMALS: dict[str, int] = {c.name: c.decimals for c in COLUMNS if c.decimals is not None}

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
