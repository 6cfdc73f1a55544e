"""The experiment spec (SPEC.md section 9): validated pydantic models, loading and overrides.

Every key has a default except ``name``, ``controller.model`` and ``reference.shape``. Keys
are forbidden unless declared (a misspelled key fails with a suggestion). :func:`load_spec`
reads a YAML file safely; :func:`resolve` fills the defaults that depend on the reference
(a path's start pose and duration) so that ``spec.yaml`` in a run folder shows every value.
"""

from __future__ import annotations

import difflib
import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from rmpc_cli.errors import SpecError


def _not_bool(value: Any) -> Any:
    """Refuse YAML booleans where a number is expected (pydantic would read true as 1)."""
    if isinstance(value, bool):
        raise ValueError(f"expected a number, got a boolean ({str(value).lower()})")
    return value


NotBool = BeforeValidator(_not_bool)
Positive = Annotated[float, NotBool, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, NotBool, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, NotBool, Field(allow_inf_nan=False)]
Count = Annotated[int, NotBool, Field(ge=1, le=1000)]

MODELS = ("baseline", "weight_tuning", "position", "velocity", "nmpc")
SIGNAL_SHAPES = ("step", "sine")
PATH_SHAPES = ("lane_change", "double_lane_change", "circle", "figure_eight", "waypoints", "track")
#: A cross-field error names its field as "@field: message" so it is reported at that key.
FIELD_TAG = "@"
NAME_PATTERN = re.compile(r"^[A-Za-z0-9_-]+$")


class _Block(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class Vehicle(_Block):
    """Vehicle geometry and limits."""

    speed: Positive = Field(10.0, description="V, constant speed [m/s]")
    lf: Positive = Field(1.105, description="centre of mass to front axle [m]")
    lr: Positive = Field(1.738, description="centre of mass to rear axle [m]")
    max_steer: Annotated[float, NotBool, Field(gt=0.0, lt=math.pi / 2)] = Field(
        0.61, description="|delta_f| limit [rad]"
    )
    max_steer_rate: Positive = Field(0.5, description="|d delta_f / dt| limit [rad/s]")
    width: Positive = Field(1.8, description="vehicle width, for lane keeping [m]")


class InitialState(_Block):
    """Initial plant state and steering angle."""

    x: Finite = Field(0.0, description="[m]")
    y: Finite = Field(0.0, description="[m]")
    psi: Finite = Field(0.0, description="heading [rad]")
    delta: Finite = Field(0.0, description="steering angle before the first step [rad]")


class Plant(_Block):
    """The simulated (true) vehicle."""

    integrator: Literal["rk4", "euler"] = Field("rk4", description="rk4 | euler")
    substeps: Count = Field(4, description="sub-steps per sample")
    lr_scale: Positive = Field(1.0, description="plant l_r = vehicle.lr * lr_scale")
    speed_scale: Positive = Field(1.0, description="plant V = vehicle.speed * speed_scale")
    initial: InitialState | None = Field(
        None, description="initial state; default origin, or a path's start and heading"
    )


class Weights(_Block):
    """MATLAB-style weights: each multiplies its error before squaring (paper eqs. 10-12)."""

    output: NonNegative = Field(10.0, description="W_y on the lateral error [1/m]")
    heading: NonNegative = Field(0.0, description="weight on the heading error [1/rad]")
    input: NonNegative = Field(0.0, description="W_u on beta [1/rad]")
    input_rate: NonNegative = Field(0.1, description="W_du on beta moves [1/rad]")


class Controller(_Block):
    """The MPC controller."""

    model: Literal["baseline", "weight_tuning", "position", "velocity", "nmpc"] = Field(
        description="REQUIRED: baseline | weight_tuning | position | velocity | nmpc"
    )
    ts: Positive = Field(0.2, description="sample time Ts [s]")
    horizon: Count = Field(10, description="prediction horizon p")
    control_horizon: Count = Field(
        5, description="control horizon m <= p (moves blocked after m)"
    )
    weights: Weights = Field(default_factory=Weights)  # type: ignore[arg-type]
    alpha: Positive = Field(1.0, description="weight scaling (paper: 2.8)")
    alpha_rule: Literal["aggressive", "paper"] = Field(
        "aggressive", description="aggressive: W_y*a, W_u/a, W_du/a; paper: eqs. 13-15"
    )
    linearize: Literal["current", "trajectory"] = Field(
        "current", description="position only: current | trajectory"
    )
    solver: str = Field("default", description="default (fast path) or a CVXPY solver name")

    @field_validator("solver")
    @classmethod
    def _solver_name(cls, value: str) -> str:
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", value):
            raise ValueError(f"not a solver name: {value!r}")
        return value.lower()

    @model_validator(mode="after")
    def _horizons(self) -> Controller:
        if self.control_horizon > self.horizon:
            raise ValueError(
                f"{FIELD_TAG}control_horizon: control_horizon ({self.control_horizon}) must"
                f" not exceed horizon ({self.horizon})"
            )
        if self.model == "baseline" and self.alpha != 1.0:
            raise ValueError(
                f"{FIELD_TAG}alpha: baseline has alpha fixed at 1 (got {self.alpha}); use"
                " model: weight_tuning"
            )
        return self


class _Ref(_Block):
    pass


class StepRef(_Ref):
    """Step of ``amplitude`` m at ``t_step`` s (signal)."""

    shape: Literal["step"]
    amplitude: Finite = Field(1.0, description="[m]")
    t_step: NonNegative = Field(1.0, description="[s]")
    preview: bool = Field(True, description="controller sees y_ref over the horizon")


class SineRef(_Ref):
    """``amplitude * sin(2 pi frequency t + phase)`` (signal)."""

    shape: Literal["sine"]
    amplitude: Finite = Field(1.0, description="[m]")
    frequency: NonNegative = Field(0.1, description="[Hz]")
    phase: Finite = Field(0.0, description="[rad]")
    preview: bool = Field(True, description="controller sees y_ref over the horizon")


class LaneChangeRef(_Ref):
    """Single lane change along +x (path)."""

    shape: Literal["lane_change"]
    offset: Finite = Field(3.5, description="lateral offset [m]")
    start: NonNegative = Field(20.0, description="x where the change starts [m]")
    length: Positive = Field(30.0, description="longitudinal length of the change [m]")
    lane_width: Positive = Field(3.5, description="lane width, for lane keeping [m]")


class DoubleLaneChangeRef(_Ref):
    """ISO 3888-1 double lane change (path)."""

    shape: Literal["double_lane_change"]
    start: NonNegative = Field(20.0, description="approach straight before the course [m]")
    vehicle_width: Positive = Field(1.8, description="sets the cone-lane widths [m]")
    lane_width: Positive = Field(3.5, description="lane width outside the cone lanes [m]")


class CircleRef(_Ref):
    """Circle from the origin heading +x, turning left (path)."""

    shape: Literal["circle"]
    radius: Positive = Field(40.0, description="[m]")
    lane_width: Positive = Field(3.5, description="lane width, for lane keeping [m]")


class FigureEightRef(_Ref):
    """Figure eight from the origin heading +x: a left loop, then a right loop (path)."""

    shape: Literal["figure_eight"]
    radius: Positive = Field(30.0, description="loop radius [m]")
    lane_width: Positive = Field(3.5, description="lane width, for lane keeping [m]")


class WaypointsRef(_Ref):
    """Smoothed, arc-length parameterized curve through CSV waypoints (path)."""

    shape: Literal["waypoints"]
    file: str = Field(description="CSV with x,y columns, relative to the spec file's folder")
    smoothing: NonNegative = Field(0.0, description="smoothing factor per point [m^2]")
    lane_width: Positive = Field(3.5, description="lane width, for lane keeping [m]")


class TrackRef(_Ref):
    """Our stand-in for the paper's Fig. 9 'complete trajectory' (path)."""

    shape: Literal["track"]
    lane_width: Positive = Field(3.5, description="lane width, for lane keeping [m]")


ReferenceSpec = Annotated[
    StepRef
    | SineRef
    | LaneChangeRef
    | DoubleLaneChangeRef
    | CircleRef
    | FigureEightRef
    | WaypointsRef
    | TrackRef,
    Field(discriminator="shape"),
]

NoiseChannel = Literal["x", "y", "psi"]


class Disturbance(_Block):
    """Measurement disturbances (applied to what the controller sees, never to the plant)."""

    output_noise_std: NonNegative = Field(0.0, description="Gaussian noise std (paper 0.05)")
    output_offset: Finite = Field(0.0, description="constant bias on the measured y [m]")
    noise_on: list[NoiseChannel] = Field(
        default_factory=lambda: ["y"],  # type: ignore[arg-type]
        description="measured outputs with noise: x, y, psi"
    )
    seed: Annotated[int, NotBool, Field(ge=0)] = Field(0, description="numpy Generator seed")

    @field_validator("noise_on")
    @classmethod
    def _unique(cls, value: list[str]) -> list[str]:
        if len(set(value)) != len(value):
            raise ValueError(f"repeated output in {value}")
        return value


class Simulation(_Block):
    """Closed-loop simulation length."""

    duration: Positive | None = Field(
        None, description="[s]; default 20, or the time to drive a path once"
    )


class ExperimentSpec(_Block):
    """One experiment: everything a run needs."""

    name: str = Field(description="REQUIRED: results/<name>/; letters, digits, - and _")
    description: str = ""
    vehicle: Vehicle = Field(default_factory=Vehicle)  # type: ignore[arg-type]
    plant: Plant = Field(default_factory=Plant)  # type: ignore[arg-type]
    controller: Controller
    reference: ReferenceSpec
    disturbance: Disturbance = Field(default_factory=Disturbance)  # type: ignore[arg-type]
    simulation: Simulation = Field(default_factory=Simulation)  # type: ignore[arg-type]
    sweep: dict[str, list[Any]] = Field(default_factory=dict)

    @field_validator("name")
    @classmethod
    def _plain_name(cls, value: str) -> str:
        if not NAME_PATTERN.fullmatch(value):
            raise ValueError(
                f"{value!r} is not a plain folder name (letters, digits, '-' and '_' only)"
            )
        return value

    @field_validator("sweep")
    @classmethod
    def _sweep_lists(cls, value: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in value.items():
            if not values:
                raise ValueError(f"sweep.{key} has no values")
        return value

    @property
    def is_path(self) -> bool:
        """True when the reference is a planar path (not a signal)."""
        return self.reference.shape in PATH_SHAPES


# --------------------------------------------------------------------------- loading

DEFAULT_DURATION_S = 20.0


class _UniqueKeyLoader(yaml.SafeLoader):
    """Safe loader that rejects duplicate mapping keys (PyYAML silently keeps the last)."""


def _construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    seen: set[Any] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node)
        if key in seen:
            mark = key_node.start_mark
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", mark
            )
        seen.add(key)
    return loader.construct_mapping(node)


_UniqueKeyLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping
)


def _key_lines(text: str) -> dict[tuple[str, ...], int]:
    """Map each key path of a YAML document to its 1-based line, for error messages."""
    lines: dict[tuple[str, ...], int] = {}
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError:
        return lines

    def walk(node: yaml.Node, path: tuple[str, ...]) -> None:
        if isinstance(node, yaml.MappingNode):
            for key_node, value_node in node.value:
                sub = (*path, str(key_node.value))
                lines[sub] = key_node.start_mark.line + 1
                walk(value_node, sub)

    if root is not None:
        walk(root, ())
    return lines


def parse_yaml(text: str, source: str) -> dict[str, Any]:
    """Parse YAML text safely into a mapping, raising :class:`SpecError` on any problem."""
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark else source
        what = exc.problem or exc.context or "invalid YAML"
        if "could not determine a constructor" in str(exc):
            what = f"{what} (only plain YAML is allowed: tags that build objects are refused)"
        raise SpecError(f"{where}: YAML error: {what}") from None
    except yaml.YAMLError as exc:
        raise SpecError(f"{source}: YAML error: {exc}") from None
    if data is None:
        raise SpecError(f"{source}: the file is empty; expected a mapping with name, controller"
                        " and reference")
    if not isinstance(data, dict):
        raise SpecError(
            f"{source}: the top level must be a mapping of keys, not a {type(data).__name__}"
        )
    return data


def _suggest(model: type[BaseModel], key: str) -> str:
    names = list(model.model_fields)
    close = difflib.get_close_matches(key, names, n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else f" (allowed: {', '.join(names)})"


def _model_at(loc: tuple[str | int, ...], data: dict[str, Any]) -> type[BaseModel] | None:
    """The pydantic model that owns the mapping at ``loc`` (for did-you-mean suggestions)."""
    model: type[BaseModel] = ExperimentSpec
    node: Any = data
    for part in loc:
        if model is ExperimentSpec and part == "reference":
            shape = node.get("reference", {}).get("shape") if isinstance(node, dict) else None
            sub = REFERENCE_MODELS.get(str(shape))
            if sub is None:
                return None
            model, node = sub, node.get("reference")
            continue
        field = model.model_fields.get(str(part))
        if field is None:
            return None
        annotation = field.annotation
        candidates = [a for a in getattr(annotation, "__args__", (annotation,))
                      if isinstance(a, type) and issubclass(a, BaseModel)]
        if not candidates:
            return None
        model = candidates[0]
        node = node.get(part) if isinstance(node, dict) else None
    return model


REFERENCE_MODELS: dict[str, type[_Ref]] = {
    "step": StepRef,
    "sine": SineRef,
    "lane_change": LaneChangeRef,
    "double_lane_change": DoubleLaneChangeRef,
    "circle": CircleRef,
    "figure_eight": FigureEightRef,
    "waypoints": WaypointsRef,
    "track": TrackRef,
}


def _format_errors(
    exc: ValidationError, data: dict[str, Any], source: str, lines: dict[tuple[str, ...], int]
) -> list[str]:
    problems = []
    for err in exc.errors():
        loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and p in REFERENCE_MODELS
                                                   and err["loc"][:1] == ("reference",)))
        key = ".".join(str(p) for p in loc) or "(top level)"
        line = lines.get(tuple(str(p) for p in loc))
        where = f"{source}:{line}" if line else source
        kind = err["type"]
        if kind == "extra_forbidden":
            owner = _model_at(loc[:-1], data)
            hint = _suggest(owner, str(loc[-1])) if owner else ""
            msg = f"unknown key{hint}"
        elif kind == "missing":
            msg = "required key is missing"
        elif kind == "union_tag_invalid":
            msg = (f"unknown reference shape {err['input'].get('shape')!r}; choose one of "
                   + ", ".join(REFERENCE_MODELS))
            key = f"{key}.shape"
            line = lines.get((*(str(p) for p in loc), "shape"), line)
            where = f"{source}:{line}" if line else source
        elif kind == "union_tag_not_found":
            msg = "required key 'shape' is missing (one of " + ", ".join(REFERENCE_MODELS) + ")"
            key = f"{key}.shape"
        elif kind == "literal_error":
            msg = f"{err['input']!r} is not allowed; {err['msg'].lower()}"
        else:
            msg = err["msg"]
            if msg.startswith("Value error, "):
                msg = msg[len("Value error, "):]
            if msg.startswith(FIELD_TAG):
                field, _, msg = msg[len(FIELD_TAG):].partition(": ")
                loc = (*loc, field)
                key = ".".join(str(p) for p in loc)
                line = lines.get(tuple(str(p) for p in loc)) or line
                where = f"{source}:{line}" if line else source
            if kind not in ("value_error",) and "input" in err and not isinstance(
                err["input"], dict
            ):
                msg = f"{msg} (got {err['input']!r})"
        problems.append(f"{where}: {key}: {msg}")
    return problems


def validate_data(
    data: dict[str, Any], source: str = "<spec>", text: str | None = None
) -> ExperimentSpec:
    """Validate a parsed mapping into an :class:`ExperimentSpec` or raise :class:`SpecError`."""
    lines = _key_lines(text) if text is not None else {}
    try:
        return ExperimentSpec.model_validate(data)
    except ValidationError as exc:
        raise SpecError(_format_errors(exc, data, source, lines)) from None


def read_spec_file(path: Path) -> tuple[dict[str, Any], str]:
    """Read and parse a spec file, returning ``(mapping, text)``."""
    if not path.exists():
        raise SpecError(f"{path}: no such file")
    if path.is_dir():
        raise SpecError(f"{path}: is a folder, not a spec file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{path}: cannot read: {exc}") from None
    return parse_yaml(text, str(path)), text


def parse_override(item: str) -> tuple[str, Any]:
    """Split a ``--set KEY=VALUE`` item; the value is parsed as a YAML scalar or list."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*",
                                                 key):
        raise SpecError(f"--set {item!r}: expected KEY=VALUE with a dotted key, e.g. "
                        "controller.alpha=2.8")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key, value


def set_dotted(data: dict[str, Any], key: str, value: Any) -> dict[str, Any]:
    """Return a copy of ``data`` with the dotted ``key`` set to ``value``."""
    out: dict[str, Any] = dict(data)
    parts = key.split(".")
    node = out
    for part in parts[:-1]:
        child = node.get(part)
        child = dict(child) if isinstance(child, dict) else {}
        node[part] = child
        node = child
    node[parts[-1]] = value
    return out


def get_dotted(data: dict[str, Any], key: str) -> Any:
    """Value at a dotted ``key`` of a nested mapping (KeyError if absent)."""
    node: Any = data
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(key)
        node = node[part]
    return node


def load_spec(path: Path, overrides: list[str] | tuple[str, ...] = ()) -> ExperimentSpec:
    """Load, override (``--set`` items) and validate a spec file."""
    data, text = read_spec_file(path)
    for item in overrides:
        key, value = parse_override(item)
        data = set_dotted(data, key, value)
    return validate_data(data, str(path), text if not overrides else None)


def spec_to_data(spec: ExperimentSpec) -> dict[str, Any]:
    """The spec as plain JSON-compatible data (every key present)."""
    return spec.model_dump(mode="json")


def dump_yaml(data: dict[str, Any]) -> str:
    """YAML text of a spec mapping, keys in declaration order, floats round-tripping."""
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False, allow_unicode=True)
