"""Scenario files: the team, vehicle, group trajectory, shape schedule and rates.

A scenario is TOML, loaded and validated once at the boundary into frozen dataclasses
(docs/contributing.md §4). Every mistake raises :class:`zform.errors.InvalidScenario`
naming the file, the dotted field and what the field accepts. Built-in scenarios ship in
``zform/scenarios/*.toml`` and are addressed by name (``square-to-line``).

Conventions: robots are numbered 1..N as in the paper; sender index 0 is the virtual
leader (the group reference), when the scenario has one. Times are seconds of mission time.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from zform.errors import InvalidParameter, InvalidScenario

ALLOWED_TOP = {
    "name",
    "description",
    "robots",
    "duration_s",
    "leader",
    "initial_assignment",
    "vehicle",
    "trajectory",
    "formation",
    "planner",
    "rates",
    "mocap",
    "network",
    "control",
    "bounds",
    "safety",
}


@dataclass(frozen=True)
class ShapeStep:
    """One entry of the shape schedule: reach ``shape`` over [start_s, start_s + duration_s].

    The first entry is the initial shape (its times are ignored: the team starts in it).
    """

    shape: str
    params: dict[str, float]
    start_s: float
    duration_s: float


@dataclass(frozen=True)
class TrajectorySpec:
    """Group trajectory g(t): ``hover`` at ``waypoints[0]`` or a min-snap spline through them."""

    kind: str  # "hover" | "waypoints"
    waypoints: tuple[tuple[float, float, float, float], ...]
    mean_speed_mps: float
    order: int
    start_s: float
    speed_factor: float


#: ``formation.assignment``: how robots come to own the slots of each new shape.
#: "local": Algorithm 2; the trades that the shapes alone decide are resolved by every robot
#: at the change's start, the handshake makes the rest (docs/model.md §8).
#: "live": Algorithm 2 with every trade made by the handshake, as published.
#: "optimal": the Hungarian (CAPT) assignment of each new shape (no pairwise trade improves
#: it); the handshake trades for robots that are off their slots.
ASSIGNMENT_RULES = ("local", "live", "optimal")


@dataclass(frozen=True)
class FormationSpec:
    """Formation parameters: range h (A3), d_r (A4), Δ (eq. (10)) and the rules in force."""

    range_m: float
    effective_diameter_m: float
    delta_m: float
    confidence: str  # "uniform" | "distance"
    assignment: str  # one of ASSIGNMENT_RULES
    progress: str  # "linear" | "constant-snap"
    shapes: tuple[ShapeStep, ...]
    # The paper requires h >= Δ; a scenario may fly below it only by saying so (reported).
    allow_range_below_delta: bool = False


@dataclass(frozen=True)
class PlannerSpec:
    """Follower QP parameters (eq. (6)); defaults are the paper's (Sect. V)."""

    order: int = 10
    horizon_s: float = 1.0
    kappa: tuple[float, ...] = (1.0, 2.0 / 3.0, 1.0 / 9.0)
    continuity: int = 3
    continuity_source: str = "plan"  # "plan" | "state"


@dataclass(frozen=True)
class RatesSpec:
    """Loop rates of the paper's experiments (Sect. V), Hz."""

    physics_hz: float = 1000.0
    mocap_hz: float = 150.0
    command_hz: float = 50.0
    plan_hz: float = 40.0


@dataclass(frozen=True)
class MocapSpec:
    position_noise_m: float = 0.0005
    yaw_noise_rad: float = 0.002
    latency_s: float = 0.0


@dataclass(frozen=True)
class NetworkSpec:
    """Injected message faults between agents (plan messages)."""

    loss: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0  # the delay is uniform in delay ± jitter (never below 0)
    # Mean run of consecutive losses (Gilbert-Elliott: all lost in the bad state, none in the
    # good one, overall loss equal to ``loss``); 0: independent losses.
    burst_messages: float = 0.0


@dataclass(frozen=True)
class ControlSpec:
    """Agent-side SE(3) gains scale and the trade protocol timeout."""

    position_gain_scale: float = 1.0
    trade_timeout_s: float = 0.25
    command_timeout_s: float = 0.25


@dataclass(frozen=True)
class BoundsSpec:
    """Inequality constraints of eq. (6): the flight box and actuator limits (per axis).

    When a scenario sets them, each replan is solved with piqp (``zform.planner``); an
    infeasible one falls back to the documented safe plan (stop smoothly, then hold).
    """

    position_min: tuple[float, float, float]
    position_max: tuple[float, float, float]
    velocity_max: tuple[float, float, float]
    acceleration_max: tuple[float, float, float]


@dataclass(frozen=True)
class SeparationConfig:
    """Parameters of the separation layer (scenario section ``[safety]``); SI units.

    Attributes
    ----------
    enabled : bool
        Off, plans pass unfiltered (the baseline rows of ``zform bench faults``).
    separation_m : float
        D_sep: least distance kept between a robot's plan and a neighbour's predicted
        position, on top of the margins. Contact of two Hummingbirds is at 0.54 m.
    tracking_error_m : float
        e: how far a robot's centre may be from its own plan (checked at run time).
    deviation_accel : float, m/s^2
        A_dev: bound on the acceleration with which a robot's flight may depart from the
        last plan its neighbours heard (its later replans and its own layer's action).
    max_age_s : float
        The oldest information the argument covers; older is counted (the margin still
        grows with the true age).
    clock_offset_s : float
        Residual disagreement between the robots' clocks (0 on one host, A2).
    max_accel : float, m/s^2
        A: acceleration authority of the filter (the robot's acceleration reference).
    gain : float, 1/s
        k of the barrier ``h'' + 2 k h' + k^2 h >= 0``.
    box_min, box_max : (3,) m
        The flight box; ``box_min[2]`` is the minimum altitude.
    wall_margin_m : float
        Distance kept from the faces of the box.
    step_s : float
        Step of the simulated reference when the filter acts.
    """

    enabled: bool = True
    separation_m: float = 0.56
    tracking_error_m: float = 0.03
    deviation_accel: float = 1.0
    max_age_s: float = 0.6
    clock_offset_s: float = 0.0
    max_accel: float = 3.0
    gain: float = 4.0
    box_min: tuple[float, float, float] = (-50.0, -50.0, 0.2)
    box_max: tuple[float, float, float] = (50.0, 50.0, 20.0)
    wall_margin_m: float = 0.1
    step_s: float = 0.05

    def __post_init__(self) -> None:
        for name in (
            "separation_m",
            "deviation_accel",
            "max_age_s",
            "max_accel",
            "gain",
            "step_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InvalidParameter(f"safety.{name}: expected a positive number, got {value!r}")
        for name in ("tracking_error_m", "clock_offset_s", "wall_margin_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise InvalidParameter(f"safety.{name}: expected a number >= 0, got {value!r}")
        lo, hi = np.asarray(self.box_min), np.asarray(self.box_max)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(hi - lo <= 2.0 * self.wall_margin_m):
            raise InvalidParameter(
                f"safety.box_min/box_max: expected (3,) corners with max - min > 2 wall "
                f"margins, got {self.box_min!r} and {self.box_max!r}"
            )

    def margin(self, age_s: NDArray[np.float64], speed: NDArray[np.float64]) -> NDArray[np.float64]:
        """D_ij for neighbours of the given ages (s) and speeds (m/s), m (module docstring)."""
        return (
            self.separation_m
            + 2.0 * self.tracking_error_m
            + 0.5 * self.deviation_accel * np.square(np.maximum(age_s, 0.0))
            + speed * self.clock_offset_s
        )


@dataclass(frozen=True)
class Scenario:
    """A validated scenario."""

    name: str
    description: str
    robots: int
    duration_s: float
    leader: str  # "virtual" | "robot"
    initial_assignment: str  # "random" | "ordered"
    vehicle_file: str | None
    trajectory: TrajectorySpec
    formation: FormationSpec
    planner: PlannerSpec = field(default_factory=PlannerSpec)
    rates: RatesSpec = field(default_factory=RatesSpec)
    mocap: MocapSpec = field(default_factory=MocapSpec)
    network: NetworkSpec = field(default_factory=NetworkSpec)
    control: ControlSpec = field(default_factory=ControlSpec)
    bounds: BoundsSpec | None = None
    safety: SeparationConfig = field(default_factory=SeparationConfig)
    source: str | None = None

    @property
    def transitions(self) -> tuple[ShapeStep, ...]:
        """The shape changes after the initial shape, in time order."""
        return self.formation.shapes[1:]

    def with_overrides(
        self,
        *,
        range_m: float | None = None,
        speed_factor: float | None = None,
        assignment: str | None = None,
        loss: float | None = None,
        delay_ms: float | None = None,
        jitter_ms: float | None = None,
        burst_messages: float | None = None,
        robots: int | None = None,
        safety: bool | None = None,
        allow_range_below_delta: bool | None = None,
    ) -> Scenario:
        """Return a copy with CLI overrides applied and validated."""
        s = self
        if allow_range_below_delta is not None:
            s = replace(
                s, formation=replace(s.formation, allow_range_below_delta=allow_range_below_delta)
            )
        if range_m is not None:
            _check_positive(s.source, "formation.range_m", range_m)
            s = replace(s, formation=replace(s.formation, range_m=float(range_m)))
            _check_range(s.source, s.formation)
        if safety is not None:
            s = replace(s, safety=replace(s.safety, enabled=bool(safety)))
        if assignment is not None:
            _check_choice(s.source, "formation.assignment", assignment, ASSIGNMENT_RULES)
            s = replace(s, formation=replace(s.formation, assignment=assignment))
        if speed_factor is not None:
            # The whole mission runs faster: the group trajectory and the shape schedule alike
            # (Study 2 flies "the same leader path and shape specification" at several speeds).
            _check_positive(s.source, "trajectory.speed_factor", speed_factor)
            k = float(speed_factor) / s.trajectory.speed_factor
            shapes = tuple(
                replace(st, start_s=st.start_s / k, duration_s=st.duration_s / k)
                for st in s.formation.shapes
            )
            s = replace(
                s,
                duration_s=s.duration_s / k,
                trajectory=replace(
                    s.trajectory, speed_factor=float(speed_factor), start_s=s.trajectory.start_s / k
                ),
                formation=replace(s.formation, shapes=shapes),
            )
        net = s.network
        if loss is not None:
            if not 0.0 <= loss < 1.0:
                raise InvalidScenario(s.source, "network.loss", "a probability in [0, 1)", loss)
            net = replace(net, loss=float(loss))
        if delay_ms is not None:
            _check_nonneg(s.source, "network.delay_ms", delay_ms)
            net = replace(net, delay_ms=float(delay_ms))
        if jitter_ms is not None:
            _check_nonneg(s.source, "network.jitter_ms", jitter_ms)
            net = replace(net, jitter_ms=float(jitter_ms))
        if burst_messages is not None:
            _check_burst(s.source, burst_messages)
            net = replace(net, burst_messages=float(burst_messages))
        s = replace(s, network=net)
        if robots is not None:
            if robots < 2 or robots > 64:
                raise InvalidScenario(s.source, "robots", "an integer in [2, 64]", robots)
            s = replace(s, robots=int(robots))
        return s


# --------------------------------------------------------------------------- loading


def builtin_names() -> list[str]:
    """Names of the scenarios shipped with zform."""
    folder = resources.files("zform") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str) -> Scenario:
    """Load a built-in scenario by name or a TOML file by path, validated.

    Raises
    ------
    InvalidScenario
        naming the file, the field and what it accepts.
    """
    path = Path(name_or_path)
    if name_or_path in builtin_names() and not path.exists():
        text = (resources.files("zform") / "scenarios" / f"{name_or_path}.toml").read_text()
        source = f"<builtin {name_or_path}>"
    else:
        if not path.exists():
            raise InvalidScenario(
                str(path),
                "<file>",
                f"an existing TOML file or a built-in name ({', '.join(builtin_names())})",
            )
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise InvalidScenario(
                str(path), "<file>", "a readable UTF-8 TOML file", str(exc)
            ) from exc
        source = str(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidScenario(source, "<toml>", "valid TOML syntax", str(exc)) from exc
    return scenario_from_mapping(data, source)


def scenario_from_mapping(data: dict[str, Any], source: str | None = None) -> Scenario:
    """Validate a parsed TOML mapping into a :class:`Scenario`."""
    _no_unknown(source, "", data, ALLOWED_TOP)
    name = _str(source, "name", data.get("name", "unnamed"))
    description = _str(source, "description", data.get("description", ""))
    robots = _int(source, "robots", _required(source, "robots", data), 2, 64)
    duration = _float(source, "duration_s", _required(source, "duration_s", data), 0.5, 3600.0)
    leader = _choice(source, "leader", data.get("leader", "virtual"), ("virtual", "robot"))
    init = _choice(
        source,
        "initial_assignment",
        data.get("initial_assignment", "random"),
        ("random", "ordered"),
    )
    vehicle = data.get("vehicle", {})
    _table(source, "vehicle", vehicle)
    _no_unknown(source, "vehicle", vehicle, {"file"})
    vehicle_file = vehicle.get("file")
    if vehicle_file is not None:
        vehicle_file = _str(source, "vehicle.file", vehicle_file)
        if source and not source.startswith("<") and not Path(vehicle_file).is_absolute():
            vehicle_file = str(Path(source).parent / vehicle_file)
        _check_vehicle_file(source, vehicle_file)

    trajectory = _trajectory(source, data.get("trajectory", {}))
    formation = _formation(source, data.get("formation"), robots)
    planner = _planner(source, data.get("planner", {}))
    rates = _rates(source, data.get("rates", {}))
    mocap = _section(source, "mocap", data.get("mocap", {}), MocapSpec, nonneg=True)
    network = _section(source, "network", data.get("network", {}), NetworkSpec, nonneg=True)
    if network.loss >= 1.0:
        raise InvalidScenario(source, "network.loss", "a probability in [0, 1)", network.loss)
    _check_burst(source, network.burst_messages)
    control = _section(source, "control", data.get("control", {}), ControlSpec, nonneg=False)
    bounds = _bounds(source, data["bounds"]) if "bounds" in data else None
    safety = _safety(source, data.get("safety", {}))
    last_end = max((s.start_s + s.duration_s for s in formation.shapes[1:]), default=0.0)
    if last_end > duration:
        raise InvalidScenario(
            source, "duration_s", f">= the end of the last shape change ({last_end:g} s)", duration
        )
    return Scenario(
        name=name,
        description=description,
        robots=robots,
        duration_s=duration,
        leader=leader,
        initial_assignment=init,
        vehicle_file=vehicle_file,
        trajectory=trajectory,
        formation=formation,
        planner=planner,
        rates=rates,
        mocap=mocap,
        network=network,
        control=control,
        bounds=bounds,
        safety=safety,
        source=source,
    )


# --------------------------------------------------------------------------- sections


def _check_vehicle_file(source: str | None, vehicle_file: str) -> None:
    """Load the vehicle file a scenario names, so that a broken one is reported when the
    scenario is loaded (one error, exit code 2 in the CLI) rather than later in a world,
    an agent or a simulator worker process."""
    from zform.vehicle.params import load_vehicle

    if not Path(vehicle_file).is_file():
        raise InvalidScenario(source, "vehicle.file", "an existing vehicle TOML file", vehicle_file)
    try:
        load_vehicle(vehicle_file)
    except InvalidScenario as exc:
        where = source if source is not None else "the scenario"
        raise InvalidScenario(
            exc.path, exc.field, f"{exc.allowed}, in the vehicle file {where} names", exc.got
        ) from exc


def _trajectory(source: str | None, t: Any) -> TrajectorySpec:
    _table(source, "trajectory", t)
    _no_unknown(
        source,
        "trajectory",
        t,
        {"kind", "waypoints", "mean_speed_mps", "order", "start_s", "speed_factor"},
    )
    kind = _choice(source, "trajectory.kind", t.get("kind", "hover"), ("hover", "waypoints"))
    raw = t.get("waypoints", [[0.0, 0.0, 1.5, 0.0]])
    if not isinstance(raw, list) or not raw:
        raise InvalidScenario(source, "trajectory.waypoints", "a non-empty list of [x, y, z, yaw]")
    points = []
    for k, w in enumerate(raw):
        f = f"trajectory.waypoints[{k}]"
        if not isinstance(w, list) or len(w) not in (3, 4):
            raise InvalidScenario(source, f, "a list [x, y, z] or [x, y, z, yaw] of numbers", w)
        vals = [_float(source, f, v, -1e4, 1e4) for v in w]
        if len(vals) == 3:
            vals.append(0.0)
        if vals[2] < 0.3:
            raise InvalidScenario(source, f + "[2]", "an altitude z >= 0.3 m", vals[2])
        points.append((vals[0], vals[1], vals[2], vals[3]))
    if kind == "waypoints" and len(points) < 2:
        raise InvalidScenario(
            source, "trajectory.waypoints", "at least 2 waypoints for kind 'waypoints'"
        )
    return TrajectorySpec(
        kind=kind,
        waypoints=tuple(points),
        mean_speed_mps=_float(
            source, "trajectory.mean_speed_mps", t.get("mean_speed_mps", 0.5), 0.01, 20.0
        ),
        order=_int(source, "trajectory.order", t.get("order", 7), 7, 15),
        start_s=_float(source, "trajectory.start_s", t.get("start_s", 0.0), 0.0, 3600.0),
        speed_factor=_float(
            source, "trajectory.speed_factor", t.get("speed_factor", 1.0), 0.05, 20.0
        ),
    )


def _formation(source: str | None, f: Any, robots: int) -> FormationSpec:
    if f is None:
        raise InvalidScenario(source, "formation", "a [formation] table with [[formation.shapes]]")
    _table(source, "formation", f)
    _no_unknown(
        source,
        "formation",
        f,
        {
            "range_m",
            "effective_diameter_m",
            "delta_m",
            "confidence",
            "assignment",
            "progress",
            "shapes",
            "allow_range_below_delta",
        },
    )
    d_r = _float(
        source, "formation.effective_diameter_m", f.get("effective_diameter_m", 0.7), 0.05, 10.0
    )
    delta = _float(source, "formation.delta_m", f.get("delta_m", math.sqrt(2.0) * d_r), 0.05, 20.0)
    if delta < math.sqrt(2.0) * d_r - 1e-9:
        raise InvalidScenario(
            source,
            "formation.delta_m",
            f">= sqrt(2) * d_r = {math.sqrt(2.0) * d_r:.4f} m (eq. (10))",
            delta,
        )
    raw_range = f.get("range_m", "delta")
    range_m = (
        delta if raw_range == "delta" else _float(source, "formation.range_m", raw_range, 0.05, 1e4)
    )
    shapes_raw = f.get("shapes")
    if not isinstance(shapes_raw, list) or not shapes_raw:
        raise InvalidScenario(
            source, "formation.shapes", "a non-empty array of tables [[formation.shapes]]"
        )
    steps: list[ShapeStep] = []
    last_end = -math.inf
    for k, s in enumerate(shapes_raw):
        fld = f"formation.shapes[{k}]"
        _table(source, fld, s)
        _no_unknown(source, fld, s, {"shape", "params", "start_s", "duration_s"})
        shape = _str(source, fld + ".shape", _required(source, fld + ".shape", s))
        params = s.get("params", {})
        _table(source, fld + ".params", params)
        clean: dict[str, float] = {
            str(key): v
            if isinstance(v, int) and not isinstance(v, bool)
            else _float(source, f"{fld}.params.{key}", v, -1e4, 1e4)
            for key, v in params.items()
        }
        start = _float(source, fld + ".start_s", s.get("start_s", 0.0), 0.0, 3600.0)
        dur = _float(source, fld + ".duration_s", s.get("duration_s", 0.0), 0.0, 3600.0)
        if k > 0:
            if dur <= 0.0:
                raise InvalidScenario(source, fld + ".duration_s", "a transition time > 0 s", dur)
            if start < last_end:
                raise InvalidScenario(
                    source,
                    fld + ".start_s",
                    f">= the end of the previous change ({last_end:g} s)",
                    start,
                )
            last_end = start + dur
        else:
            last_end = 0.0
        steps.append(ShapeStep(shape=shape, params=clean, start_s=start, duration_s=dur))
    spec = FormationSpec(
        range_m=range_m,
        effective_diameter_m=d_r,
        delta_m=delta,
        confidence=_choice(
            source, "formation.confidence", f.get("confidence", "uniform"), ("uniform", "distance")
        ),
        assignment=_choice(
            source, "formation.assignment", f.get("assignment", "local"), ASSIGNMENT_RULES
        ),
        progress=_choice(
            source, "formation.progress", f.get("progress", "linear"), ("linear", "constant-snap")
        ),
        shapes=tuple(steps),
        allow_range_below_delta=_bool(
            source,
            "formation.allow_range_below_delta",
            f.get("allow_range_below_delta", False),
        ),
    )
    _check_range(source, spec)
    _check_shapes(source, spec, robots)
    return spec


def _check_range(source: str | None, spec: FormationSpec) -> None:
    """h >= Δ (Sect. IV): below it two robots can close in before they hear each other."""
    if spec.range_m < spec.delta_m - 1e-9 and not spec.allow_range_below_delta:
        raise InvalidScenario(
            source,
            "formation.range_m",
            f">= formation.delta_m = {spec.delta_m:.4f} m (the paper's h >= Δ), or "
            "formation.allow_range_below_delta = true (--allow-range-below-delta)",
            spec.range_m,
        )


def _check_burst(source: str | None, burst: float) -> None:
    if burst != 0.0 and not 1.0 <= burst <= 1e4:
        raise InvalidScenario(
            source,
            "network.burst_messages",
            "0 (independent losses) or a mean run in [1, 1e4]",
            burst,
        )


SAFETY_FLOATS = (
    "separation_m",
    "tracking_error_m",
    "deviation_accel",
    "max_age_s",
    "clock_offset_s",
    "max_accel",
    "gain",
    "wall_margin_m",
    "step_s",
)


def _safety(source: str | None, t: Any) -> SeparationConfig:
    """The ``[safety]`` section: the separation layer (zform.team.separation)."""
    _table(source, "safety", t)
    _no_unknown(source, "safety", t, {"enabled", "box_min", "box_max", *SAFETY_FLOATS})
    values: dict[str, Any] = {}
    if "enabled" in t:
        values["enabled"] = _bool(source, "safety.enabled", t["enabled"])
    for key in SAFETY_FLOATS:
        if key in t:
            values[key] = _float(source, f"safety.{key}", t[key], 0.0, 1e4)
    for key in ("box_min", "box_max"):
        if key in t:
            raw = t[key]
            if not isinstance(raw, list) or len(raw) != 3:
                raise InvalidScenario(source, f"safety.{key}", "a list [x, y, z] of numbers", raw)
            values[key] = tuple(_float(source, f"safety.{key}", v, -1e4, 1e4) for v in raw)
    try:
        return replace(SeparationConfig(), **values)
    except InvalidParameter as exc:
        field_name = str(exc).split(":", 1)[0]
        raise InvalidScenario(source, field_name, str(exc).split(": ", 1)[-1]) from exc


def _check_shapes(source: str | None, spec: FormationSpec, robots: int) -> None:
    # Imported here: shapes is pure math, the scenario only validates names and geometry.
    from zform.errors import InvalidParameter, InvalidShape
    from zform.shapes import builtin_shape, check_separation

    for k, step in enumerate(spec.shapes):
        fld = f"formation.shapes[{k}]"
        try:
            shape = builtin_shape(step.shape, robots, **step.params)
        except (InvalidParameter, TypeError, ValueError) as exc:
            raise InvalidScenario(source, fld, f"a valid shape for {robots} robots: {exc}") from exc
        try:
            check_separation(shape, spec.delta_m - 1e-9)
        except InvalidShape as exc:
            raise InvalidScenario(
                source,
                fld,
                f"slots separated by at least Δ = {spec.delta_m:.3f} m (eq. (10)): {exc}",
            ) from exc


def _bounds(source: str | None, b: Any) -> BoundsSpec:
    _table(source, "bounds", b)
    names = ("position_min", "position_max", "velocity_max", "acceleration_max")
    _no_unknown(source, "bounds", b, set(names))
    values: dict[str, tuple[float, ...]] = {}
    for name in names:
        raw = _required(source, f"bounds.{name}", b)
        if not isinstance(raw, list) or len(raw) != 3:
            raise InvalidScenario(source, f"bounds.{name}", "a list of 3 numbers [x, y, z]", raw)
        values[name] = tuple(
            _float(source, f"bounds.{name}[{k}]", v, -1e4, 1e4) for k, v in enumerate(raw)
        )
    for k in range(3):
        if values["position_min"][k] >= values["position_max"][k]:
            raise InvalidScenario(
                source, f"bounds.position_max[{k}]", "> position_min", values["position_max"][k]
            )
        for name in ("velocity_max", "acceleration_max"):
            if values[name][k] <= 0.0:
                raise InvalidScenario(source, f"bounds.{name}[{k}]", "> 0", values[name][k])
    return BoundsSpec(**values)  # type: ignore[arg-type]


def _planner(source: str | None, p: Any) -> PlannerSpec:
    _table(source, "planner", p)
    _no_unknown(
        source, "planner", p, {"order", "horizon_s", "kappa", "continuity", "continuity_source"}
    )
    kappa_raw = p.get("kappa", [1.0, 2.0 / 3.0, 1.0 / 9.0])
    if not isinstance(kappa_raw, list) or not 1 <= len(kappa_raw) <= 5:
        raise InvalidScenario(
            source, "planner.kappa", "a list of 1..5 non-negative weights", kappa_raw
        )
    kappa = tuple(
        _float(source, f"planner.kappa[{k}]", v, 0.0, 1e6) for k, v in enumerate(kappa_raw)
    )
    if kappa[0] <= 0.0:
        raise InvalidScenario(
            source, "planner.kappa[0]", "> 0 (kappa_1 > 0 ensures convergence)", kappa[0]
        )
    order = _int(source, "planner.order", p.get("order", 10), 5, 16)
    continuity = _int(source, "planner.continuity", p.get("continuity", 3), 1, 4)
    return PlannerSpec(
        order=order,
        horizon_s=_float(source, "planner.horizon_s", p.get("horizon_s", 1.0), 0.1, 10.0),
        kappa=kappa,
        continuity=continuity,
        continuity_source=_choice(
            source,
            "planner.continuity_source",
            p.get("continuity_source", "plan"),
            ("plan", "state"),
        ),
    )


def _rates(source: str | None, r: Any) -> RatesSpec:
    spec = _section(source, "rates", r, RatesSpec, nonneg=False)
    for name in ("physics_hz", "mocap_hz", "command_hz", "plan_hz"):
        v = getattr(spec, name)
        if not 1.0 <= v <= 10000.0:
            raise InvalidScenario(source, f"rates.{name}", "a rate in [1, 10000] Hz", v)
    for name in ("mocap_hz", "command_hz", "plan_hz"):
        if getattr(spec, name) > spec.physics_hz:
            raise InvalidScenario(
                source, f"rates.{name}", "<= rates.physics_hz", getattr(spec, name)
            )
    return spec


def _section(source: str | None, name: str, t: Any, cls: type[Any], *, nonneg: bool) -> Any:
    _table(source, name, t)
    defaults = cls()
    allowed = set(defaults.__dataclass_fields__)
    _no_unknown(source, name, t, allowed)
    values = {}
    for key, raw in t.items():
        v = _float(source, f"{name}.{key}", raw, -1e9, 1e9)
        if (nonneg and v < 0.0) or (not nonneg and v <= 0.0):
            raise InvalidScenario(source, f"{name}.{key}", ">= 0" if nonneg else "> 0", raw)
        values[key] = v
    return replace(defaults, **values)


# --------------------------------------------------------------------------- field checks


def _required(source: str | None, fld: str, t: dict[str, Any]) -> Any:
    key = fld.rsplit(".", 1)[-1]
    if key not in t:
        raise InvalidScenario(source, fld, "a value (the field is required)")
    return t[key]


def _table(source: str | None, fld: str, v: Any) -> None:
    if not isinstance(v, dict):
        raise InvalidScenario(source, fld, "a table", v)


def _no_unknown(source: str | None, prefix: str, t: dict[str, Any], allowed: set[str]) -> None:
    for key in t:
        if key not in allowed:
            fld = f"{prefix}.{key}" if prefix else key
            raise InvalidScenario(
                source, fld, f"one of the known fields ({', '.join(sorted(allowed))})"
            )


def _str(source: str | None, fld: str, v: Any) -> str:
    if not isinstance(v, str):
        raise InvalidScenario(source, fld, "a string", v)
    return v


def _float(source: str | None, fld: str, v: Any, lo: float, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise InvalidScenario(source, fld, "a number", v)
    x = float(v)
    if not math.isfinite(x) or not lo <= x <= hi:
        raise InvalidScenario(source, fld, f"a finite number in [{lo:g}, {hi:g}]", v)
    return x


def _bool(source: str | None, fld: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise InvalidScenario(source, fld, "true or false", v)
    return v


def _int(source: str | None, fld: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise InvalidScenario(source, fld, "an integer", v)
    if not lo <= v <= hi:
        raise InvalidScenario(source, fld, f"an integer in [{lo}, {hi}]", v)
    return v


def _choice(source: str | None, fld: str, v: Any, allowed: tuple[str, ...]) -> str:
    if v not in allowed:
        raise InvalidScenario(source, fld, "one of " + ", ".join(repr(a) for a in allowed), v)
    return str(v)


def _check_positive(source: str | None, fld: str, v: float) -> None:
    if not math.isfinite(v) or v <= 0:
        raise InvalidScenario(source, fld, "a finite number > 0", v)


def _check_nonneg(source: str | None, fld: str, v: float) -> None:
    if not math.isfinite(v) or v < 0:
        raise InvalidScenario(source, fld, "a finite number >= 0", v)


def _check_choice(source: str | None, fld: str, v: str, allowed: tuple[str, ...]) -> None:
    _choice(source, fld, v, allowed)
