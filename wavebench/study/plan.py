"""What a study runs: one :class:`RunSpec` per simulation, and the seed paper's sweep.

A run is identified by the hash of everything that determines its trajectory (scenario,
controller, parameters, penetration, seed, simulated time, engine), so a study can tell a finished
run from a new one without looking at any file: the manifest is keyed by this hash. A study over
several seeds runs every configuration, the baseline too, once per seed (:func:`parse_seeds`).

Source of the sweep: the seed paper, section "Integration and Simulation Results" (Figure 3):
FollowerStopper (Stern et al. 2018) and IDM with relaxation (Cui et al. 2017, gamma 0.5 and
1.0 1/s) with v_des from 3 to 7 m/s, at 5 % and 10 % penetration, against the uncontrolled
baseline on I-210.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

from wavebench.core.scenarios import get_scenario

#: Controller names of ``wavebench.sim.controllers`` that the paper's study sweeps.
FOLLOWER_STOPPER = "follower-stopper"
IDM_RELAXATION = "idm-relaxation"

#: Controller name recorded for the all-human baseline (the humans' car-following model).
BASELINE_CONTROLLER = "idm"

#: Engines a study can simulate on (part of the run's identity): the built-in numpy engine, or
#: SUMO through :func:`wavebench.sim.sumo.run` (needs ``wavebench[sumo]``).
ENGINES: tuple[str, ...] = ("numpy", "sumo")

#: Engine of a spec that names none.
ENGINE = "numpy"

#: The paper's grid.
PAPER_PENETRATIONS: tuple[float, ...] = (0.05, 0.10)
PAPER_V_DES: tuple[float, ...] = (3.0, 4.0, 5.0, 6.0, 7.0)
PAPER_GAMMAS: tuple[float, ...] = (0.5, 1.0)

#: [s] measured time of ``--quick`` runs after the scenario's warm-up.
QUICK_HORIZON_S = 180.0


@dataclass(frozen=True)
class RunSpec:
    """One simulation of a study.

    Attributes:
        scenario_id: registered scenario id.
        controller: registered controller name; None for the all-human baseline.
        penetration: [-] CAV share, 0 for the baseline.
        params: controller parameters as sorted ``(name, value)`` pairs [SI units].
        seed: random seed of the engine.
        duration: [s] simulated time, warm-up included.
        engine: simulator of the run, one of :data:`ENGINES`.
    """

    scenario_id: str
    controller: str | None
    penetration: float
    params: tuple[tuple[str, float], ...] = field(default_factory=tuple)
    seed: int = 0
    duration: float = 0.0
    engine: str = ENGINE

    def __post_init__(self) -> None:
        if not 0.0 <= self.penetration <= 1.0:
            raise ValueError(f"RunSpec.penetration must lie in [0, 1], got {self.penetration}")
        if self.controller is None and (self.params or self.penetration):
            raise ValueError("RunSpec: the baseline has no controller parameters and penetration 0")
        if not self.duration > 0:
            raise ValueError(f"RunSpec.duration must be > 0 s, got {self.duration}")
        if list(self.params) != sorted(self.params):
            raise ValueError("RunSpec.params must be sorted by name (use RunSpec.make)")
        if self.engine not in ENGINES:
            raise ValueError(f"RunSpec.engine must be one of {', '.join(ENGINES)}, got {self.engine!r}")

    @classmethod
    def make(cls, scenario_id: str, controller: str | None, penetration: float = 0.0,
             params: dict[str, float] | None = None, seed: int = 0, duration: float = 0.0,
             engine: str = ENGINE) -> RunSpec:
        """A spec with ``params`` given as a mapping (values converted to float)."""
        pairs = tuple(sorted((k, float(v)) for k, v in (params or {}).items()))
        return cls(scenario_id, controller, float(penetration), pairs, int(seed), float(duration), engine)

    @property
    def is_baseline(self) -> bool:
        return self.controller is None

    @property
    def key(self) -> str:
        """Config hash: 16 hex digits of the SHA-256 of the canonical JSON of the run's identity.

        The engine was part of the identity before it was a field, so numpy runs keep their hashes.
        """
        identity = {**asdict(self), "params": dict(self.params)}
        text = json.dumps(identity, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def param_dict(self) -> dict[str, float]:
        return dict(self.params)

    @property
    def v_des(self) -> float | None:
        """[m/s] the controller's desired speed, None for the baseline."""
        return self.param_dict.get("v_des")

    @property
    def gamma(self) -> float | None:
        """[1/s] IDM+R relaxation gain, None for other controllers."""
        return self.param_dict.get("gamma")

    @property
    def variant(self) -> str:
        """The figure's line this run belongs to: ``baseline``, ``FS`` or ``IDM+R γ=0.5``."""
        if self.controller is None:
            return "baseline"
        if self.controller == FOLLOWER_STOPPER:
            return "FS"
        if self.controller == IDM_RELAXATION:
            return f"IDM+R γ={self.gamma:g}"
        return self.controller

    @property
    def config(self) -> tuple:
        """The run's configuration: everything but the seed (the entries table's grain)."""
        return (self.scenario_id, self.controller, self.penetration, self.params, self.duration, self.engine)

    @property
    def label(self) -> str:
        """Short human-readable description, e.g. ``FS v_des=5 at 10 %``."""
        if self.is_baseline:
            return "baseline (no CAVs)"
        return f"{self.variant} v_des={self.v_des:g} m/s at {100 * self.penetration:g} %"

    @property
    def seed_label(self) -> str:
        """:attr:`label` with the seed, e.g. ``FS v_des=5 m/s at 10 %, seed 2``."""
        return f"{self.label}, seed {self.seed}"

    def to_dict(self) -> dict:
        return {**asdict(self), "params": dict(self.params)}

    @classmethod
    def from_dict(cls, data: dict) -> RunSpec:
        return cls.make(data["scenario_id"], data["controller"], data["penetration"], data["params"],
                        data["seed"], data["duration"], data.get("engine", ENGINE))


def resolve_duration(scenario_id: str, duration: float | None, quick: bool) -> float:
    """[s] simulated time of the study's runs.

    The KPIs measure only after the scenario's warm-up, so a run must go beyond it.

    Args:
        scenario_id: registered scenario id.
        duration: [s] explicit simulated time, warm-up included; None for the scenario's own.
        quick: warm-up plus :data:`QUICK_HORIZON_S` instead (not with ``duration``).

    Raises:
        ValueError: both given, or a duration that does not exceed the warm-up.
    """
    scenario = get_scenario(scenario_id)
    if quick and duration is not None:
        raise ValueError("give either --duration or --quick, not both")
    if quick:
        return scenario.warmup + QUICK_HORIZON_S
    if duration is None:
        return scenario.duration
    if not duration > scenario.warmup:
        raise ValueError(f"--duration {duration:g} s does not exceed the warm-up of {scenario_id} "
                         f"({scenario.warmup:g} s): nothing would be measured")
    return float(duration)


#: Most seeds one ``--seeds`` may name (``0-999999999`` is a typo, not a plan).
MAX_SEEDS = 1000


def parse_seeds(text: str) -> list[int]:
    """``"0,1,2"``, ``"0-4"`` or a mix (``"0-2,7"``) -> the seeds in the order given, each once.

    The one parser of ``--seeds`` (``simulate``, ``study paper``, ``demo``).

    Raises:
        ValueError: an item that is not a seed (a non-negative integer), a range that runs
            backwards, more than :data:`MAX_SEEDS` seeds, or no seed at all.
    """
    seeds: list[int] = []
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        first, dash, last = item.partition("-")
        try:
            low, high = (int(first), int(last)) if dash else (int(item), int(item))
        except ValueError:
            raise ValueError(f"--seeds: expected seeds like 0,1,2 or 0-4, got {item!r}") from None
        if low < 0 or high < low:
            raise ValueError(f"--seeds: {item!r} is not a range of non-negative seeds")
        if high - low + len(seeds) >= MAX_SEEDS:
            raise ValueError(f"--seeds: {text!r} names more than {MAX_SEEDS} seeds")
        seeds.extend(range(low, high + 1))
    if not seeds:
        raise ValueError(f"--seeds: no seed in {text!r}")
    return list(dict.fromkeys(seeds))


def paper_plan(scenario_id: str, *, duration: float, seed: int = 0, seeds: Sequence[int] | None = None,
               penetrations: Sequence[float] = PAPER_PENETRATIONS, v_des: Sequence[float] = PAPER_V_DES,
               gammas: Sequence[float] = PAPER_GAMMAS, follower_stopper: bool = True,
               engine: str = ENGINE) -> list[RunSpec]:
    """The runs of the paper's Figure 3, per seed the baseline first.

    Args:
        scenario_id: registered scenario id.
        duration: [s] simulated time of every run (see :func:`resolve_duration`).
        seed: random seed shared by every run, so runs differ only by their controller.
        seeds: several seeds instead (:func:`parse_seeds`): every configuration, the baseline
            too, is run once per seed, so each controlled run has a baseline of its own seed.
        penetrations: [-] CAV shares, each in (0, 1].
        v_des: [m/s] desired speeds, each > 0.
        gammas: [1/s] IDM+R gains, each > 0; empty for no IDM+R runs.
        follower_stopper: include the FollowerStopper runs.
        engine: simulator of every run, one of :data:`ENGINES`.

    Raises:
        ValueError: an empty or out-of-range grid, naming the bad option.
    """
    get_scenario(scenario_id)
    if not penetrations or any(not 0.0 < p <= 1.0 for p in penetrations):
        raise ValueError(f"--penetrations must be shares in (0, 1], got {list(penetrations)}")
    if not v_des or any(not v > 0 for v in v_des):
        raise ValueError(f"--v-des must be speeds > 0 m/s, got {list(v_des)}")
    if any(not g > 0 for g in gammas):
        raise ValueError(f"--gammas must be gains > 0 1/s, got {list(gammas)}")
    if not follower_stopper and not gammas:
        raise ValueError("the sweep has no controller runs: give --gammas or keep FollowerStopper")
    if engine not in ENGINES:
        raise ValueError(f"--engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    seeds = [seed] if seeds is None else list(dict.fromkeys(int(s) for s in seeds))
    if not seeds or any(s < 0 for s in seeds):
        raise ValueError(f"--seeds must be non-negative integers, got {seeds}")
    specs = []
    for s in seeds:
        specs.append(RunSpec.make(scenario_id, None, 0.0, None, s, duration, engine))
        for p in dict.fromkeys(penetrations):
            for v in dict.fromkeys(v_des):
                if follower_stopper:
                    specs.append(RunSpec.make(scenario_id, FOLLOWER_STOPPER, p, {"v_des": v}, s, duration, engine))
                for g in dict.fromkeys(gammas):
                    specs.append(RunSpec.make(scenario_id, IDM_RELAXATION, p, {"gamma": g, "v_des": v}, s,
                                              duration, engine))
    return specs
