"""Launch configs: TOML files validated at load into frozen, typed sections.

A launch config has one table per section (``[run]``, ``[human]``, ``[data]``, ``[model]``,
``[robot]``, ``[streamer]``, ``[safety_test]``, ``[report]``); every key has a default, a
type and a documented range (see the section classes below and the three files shipped in
``launch/``). Loading rejects unknown sections and keys, wrong types and out-of-range
values with a :class:`~nao_duet.launch.exceptions.ConfigError` that names the dotted key.

Every key can be overridden on the command line with ``--set section.key=VALUE``; VALUE
is read as a TOML value (``100``, ``0.5``, ``true``, ``[1.0, 1.2]``, ``"text"``) and, if
that fails, as a bare string (``--set robot.url=tcp://nao.local:9560``). Overrides are
applied before validation, so they get the same checks and the same messages.

Units: SI throughout; the unit is in each key's name (``_s``, ``_hz``, ``_m``, ``_rad``).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nao_duet.launch.cli_args import DEFAULT_ESTOP_PORT, tcp_url_problem
from nao_duet.launch.exceptions import ConfigError

__all__ = ["tcp_url_problem"]  # the one check of a TCP address, shared with the CLI

LAUNCH_DIR = Path(__file__).resolve().parent
"""Folder of the shipped launch configs (``dry_run.toml``, ``nao.toml``, ``safety_test.toml``)."""


def _key(default: Any, doc: str, **checks: Any) -> Any:
    """A config key: its default, a one-line doc and range checks.

    Checks: ``choices`` (allowed values), ``ge``/``gt``/``le`` (numeric bounds), ``item``
    (element type of a list), ``min_len``.
    """
    return field(default=default, metadata={"doc": doc, **checks})


@dataclass(frozen=True)
class RunSection:
    """``[run]``: what kind of run, how long, where the results go."""

    mode: str = _key(
        "robot",
        "robot: NAO-angle reactor space (paper §6); character",
        choices=("robot", "character"),
    )
    duration_s: float = _key(0.0, "stop after this long [s]; 0 = when the human input ends", ge=0.0)
    out: str = _key("out/dry-run", "output folder (report, animation, telemetry, model)")
    seed: int = _key(0, "seed of the synthetic set and of training", ge=0, le=2**32 - 1)


@dataclass(frozen=True)
class HumanSection:
    """``[human]``: where the human's frames come from."""

    source: str = _key(
        "replay",
        "replay a recorded actor at its real rate, or a live ZeroMQ stream",
        choices=("replay", "zmq"),
    )
    endpoint: str = _key("tcp://127.0.0.1:5557", "ZeroMQ endpoint the subscriber connects to")
    replay_speed: float = _key(1.0, "replay speed factor (1 = real rate)", gt=0.0, le=100.0)
    max_delay_s: float = _key(
        0.25, "frames delayed longer than this are late and skipped [s]", gt=0.0
    )
    idle_timeout_s: float = _key(
        3.0, "live stream: end the run after this long without a frame [s]", gt=0.0
    )
    first_frame_timeout_s: float = _key(
        10.0, "live stream: wait this long for the first frame [s]", gt=0.0
    )


@dataclass(frozen=True)
class DataSection:
    """``[data]``: the training set and the attack that is replayed."""

    dataset: str = _key(
        "synthetic", '"synthetic" (built in) or a dataset folder like ../shared/data'
    )
    interaction: str = _key(
        "punching",
        "interaction to learn and replay",
        choices=(
            "punching",
            "kicking",
            "pushing",
            "approaching",
            "departing",
            "exchanging",
            "pointing",
            "shaking",
        ),
    )
    train_heights_m: tuple[float, ...] = _key(
        (1.1, 1.25, 1.55, 1.7), "synthetic: attack heights trained on [m]", item=float, min_len=2
    )
    test_height_m: float = _key(
        1.4, "synthetic: the attack height replayed (not trained on) [m]", gt=0.0, le=2.5
    )
    datasets: tuple[str, ...] = _key(
        ("sbu",),
        "real data: which datasets of the folder",
        item=str,
        min_len=1,
        choices=("sbu", "k3hi", "cmu"),
    )
    holdout: int = _key(
        1, "real data: how many recordings are held out of training (the last is replayed)", ge=1
    )
    max_recordings: int = _key(60, "real data: at most this many recordings are used", ge=2)
    fps: float = _key(30.0, "frame rate the data is resampled to [Hz]", gt=0.0, le=240.0)


@dataclass(frozen=True)
class ModelSection:
    """``[model]``: the interaction model."""

    kind: str = _key("fnn", "mapping net", choices=("fnn", "rnn"))
    variance: float = _key(0.9, "variance retained by each posture space", gt=0.0, le=1.0)
    time_limit_s: float = _key(60.0, "training time limit [s]", gt=0.0)
    epochs: int = _key(0, "maximum training epochs (0 = the trainer's default)", ge=0)
    val_fraction: float = _key(
        0.15,
        "share of recordings held out for early stopping and the blend's share (0 = none;"
        " a trainbr blend holds out at least 0.15)",
        ge=0.0,
        le=0.5,
    )


@dataclass(frozen=True)
class RobotSection:
    """``[robot]``: the NAO (simulated or physical) and how to approach it."""

    target: str = _key(
        "mock",
        "mock: start a simulated NAO process; url: connect to robot.url",
        choices=("mock", "url"),
    )
    url: str = _key("", "msgpack-rpc URL of the shim or a running simulator, tcp://HOST:PORT")
    token_file: str = _key("", "file holding the shim's shared secret (its --token-file)")
    physical: bool = _key(False, "a physical NAO: run the safety steps before and after moving")
    connect_timeout_s: float = _key(3.0, "connect timeout [s]", gt=0.0, le=60.0)
    call_timeout_s: float = _key(1.0, "timeout of each RPC call [s]", gt=0.0, le=60.0)
    require_estop: bool = _key(True, "physical NAO: refuse to move without the e-stop")
    estop_port: str = _key("", f"serial port of the e-stop, e.g. {DEFAULT_ESTOP_PORT}")
    stand_fraction: float = _key(
        0.1, "fraction of max speed for the move to StandInit", gt=0.0, le=0.3
    )
    exit_posture: str = _key(
        "StandInit", "posture the robot is left in", choices=("StandInit", "Stand", "StandZero")
    )
    min_stiffness: float = _key(
        0.5, "physical NAO: every joint at least this stiff before moving", ge=0.0, le=1.0
    )
    physics: str = _key(
        "auto",
        "mock: simulate the body with physics (MuJoCo; it can fall, slide, touch itself):"
        " auto = when mujoco is installed, on, off",
        choices=("auto", "on", "off"),
    )
    fail_on_physics: bool = _key(
        True,
        "physics: a run whose simulated NAO fell, lost a foot's contact or touched itself"
        " fails (false: the same findings are warnings)",
    )


@dataclass(frozen=True)
class StreamerSection:
    """``[streamer]``: the fixed-rate streamer and its safety filter."""

    rate_hz: float = _key(1.0 / 0.012, "command rate [Hz] (NAO V6 LoLA: 83.3)", gt=1.0, le=200.0)
    velocity_scale: float = _key(
        0.9, "fraction of each joint's max velocity allowed", gt=0.0, le=1.0
    )
    margin_rad: float = _key(0.02, "margin kept from the hard stops [rad]", ge=0.0, le=0.2)
    stale_after_s: float = _key(
        0.2, "no new target for this long: hold, then blend to StandInit [s]", gt=0.0
    )
    smoothing: bool = _key(True, "jerk-limited smoothing (ruckig) before the safety filter")
    balance_guard: bool = _key(
        True,
        "the chain's balance and self-collision stage (standing robot: centre of mass, ZMP,"
        " soles kept in place, arms off the body; docs/balance-and-self-collision.md)",
    )
    com_margin_m: float = _key(
        0.025, "balance stage: CoM kept this far inside the FSR polygon [m]", ge=0.0, le=0.05
    )
    zmp_margin_m: float = _key(
        0.035,
        "balance stage: ZMP estimate kept this far inside the FSR polygon [m]",
        ge=0.0,
        le=0.05,
    )
    warmup_s: float = _key(
        3.0, "move from the robot's posture to the model's resting one in this long [s]", gt=0.0
    )
    realtime_priority: int = _key(
        0,
        "SCHED_FIFO priority of the tick thread, 1-99 (needs root or CAP_SYS_NICE; refused: "
        "a warning, normal priority); 0 = normal scheduling",
        ge=0,
        le=99,
    )
    cpus: tuple[int, ...] = _key((), "CPUs the tick thread may run on; empty = any", item=int, ge=0)


@dataclass(frozen=True)
class SafetyTestSection:
    """``[safety_test]``: deliberately bad targets, to show the chain stops them."""

    enabled: bool = _key(False, "corrupt the producer's targets as below")
    overshoot_rad: float = _key(
        0.0, "add this to every target, alternating sign per joint [rad]", ge=0.0, le=10.0
    )
    jump_every: int = _key(
        0, "every Nth target jumps to the opposite joint limit (0 = never)", ge=0
    )
    nan_every: int = _key(0, "every Nth target has NaN joints (0 = never)", ge=0)
    unknown_joint: bool = _key(False, "also try one command naming a joint NAO does not have")


@dataclass(frozen=True)
class ReportSection:
    """``[report]``: what the run writes at the end."""

    animation: bool = _key(True, "write the GIF (human red, NAO blue, one 3-D space)")
    animation_fps: float = _key(
        15.0, "at most this many GIF frames per second [Hz]; it plays at real time", gt=0.0, le=60.0
    )
    animation_max_frames: int = _key(300, "at most this many GIF frames (still real time)", ge=2)


SECTIONS: dict[str, type] = {
    "run": RunSection,
    "human": HumanSection,
    "data": DataSection,
    "model": ModelSection,
    "robot": RobotSection,
    "streamer": StreamerSection,
    "safety_test": SafetyTestSection,
    "report": ReportSection,
}


@dataclass(frozen=True)
class LaunchConfig:
    """A validated launch config: one frozen section per TOML table.

    Attributes:
        source: the file it was read from (``None`` when built from defaults).
    """

    run: RunSection = field(default_factory=RunSection)
    human: HumanSection = field(default_factory=HumanSection)
    data: DataSection = field(default_factory=DataSection)
    model: ModelSection = field(default_factory=ModelSection)
    robot: RobotSection = field(default_factory=RobotSection)
    streamer: StreamerSection = field(default_factory=StreamerSection)
    safety_test: SafetyTestSection = field(default_factory=SafetyTestSection)
    report: ReportSection = field(default_factory=ReportSection)
    source: Path | None = None

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The config as plain data (sections -> keys -> values), e.g. for the run report."""
        return {
            name: {
                k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(getattr(self, name)).items()
            }
            for name in SECTIONS
        }

    def replace(self, section: str, **values: Any) -> LaunchConfig:
        """A copy with some keys of one section changed (validated like a file)."""
        raw = self.to_dict()
        raw[section].update(values)
        return build_config(raw, source=self.source)


def _type_name(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}.get(
        type(value), f"a {type(value).__name__}"
    )


def _check_scalar(key: str, value: Any, kind: type) -> Any:
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"expected true or false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"expected an integer, got {_type_name(value)} {value!r}")
        if not -(2**63) <= value < 2**63:  # TOML's integers are 64-bit
            raise ConfigError(
                key, f"expected a 64-bit integer, got one of {value.bit_length()} bits"
            )
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(key, f"expected a number, got {_type_name(value)} {value!r}")
        if not math.isfinite(value):
            raise ConfigError(key, f"expected a finite number, got {value!r}")
        return float(value)
    if not isinstance(value, str):
        raise ConfigError(key, f"expected a string, got {_type_name(value)} {value!r}")
    if "\x00" in value:  # no path, URL or name holds one; open() would raise ValueError
        raise ConfigError(key, f"must not contain a NUL byte, got {value[:60]!r}")
    return value


def _check_range(key: str, value: Any, meta: Mapping[str, Any]) -> None:
    if "choices" in meta and value not in meta["choices"]:
        allowed = ", ".join(repr(c) for c in meta["choices"])
        raise ConfigError(key, f"{value!r} is not one of {allowed}")
    if "ge" in meta and not value >= meta["ge"]:
        raise ConfigError(key, f"must be >= {meta['ge']}, got {value!r}")
    if "gt" in meta and not value > meta["gt"]:
        raise ConfigError(key, f"must be > {meta['gt']}, got {value!r}")
    if "le" in meta and not value <= meta["le"]:
        raise ConfigError(key, f"must be <= {meta['le']}, got {value!r}")


def _check_value(key: str, value: Any, f: dataclasses.Field) -> Any:
    meta = f.metadata
    if "item" in meta:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"expected a list, got {_type_name(value)} {value!r}")
        items = tuple(_check_scalar(f"{key}[{i}]", v, meta["item"]) for i, v in enumerate(value))
        if len(items) < meta.get("min_len", 0):
            raise ConfigError(key, f"needs at least {meta['min_len']} entries, got {len(items)}")
        for i, v in enumerate(items):
            _check_range(f"{key}[{i}]", v, meta)
        return items
    value = _check_scalar(key, value, type(f.default))
    _check_range(key, value, meta)
    return value


def _check_consistency(config: LaunchConfig) -> None:
    """Rules that span keys (and values no single range check can refuse)."""
    if not config.run.out.strip():
        raise ConfigError(
            "run.out", "must name the output folder (e.g. 'out/dry-run'), got an empty string"
        )
    if config.robot.target == "url":
        problem = tcp_url_problem(config.robot.url)
        if problem:
            raise ConfigError(
                "robot.url", f"expected tcp://HOST:PORT, got {config.robot.url!r}: {problem}"
            )
    if config.robot.physical and config.robot.target != "url":
        raise ConfigError(
            "robot.target", "a physical NAO (robot.physical = true) needs target = 'url'"
        )
    if config.robot.physical and config.safety_test.enabled:
        raise ConfigError(
            "safety_test.enabled",
            "safety-limit tests run against the simulator only, not a physical NAO",
        )
    if config.robot.physical and config.robot.require_estop and not config.robot.estop_port:
        raise ConfigError(
            "robot.estop_port",
            "a physical NAO requires the e-stop: give its serial port, or opt out explicitly "
            "with robot.require_estop = false",
        )
    endpoint = config.human.endpoint
    if config.human.source == "zmq" and not endpoint.startswith(("ipc://", "inproc://")):
        problem = tcp_url_problem(endpoint)
        if problem:
            raise ConfigError(
                "human.endpoint",
                f"expected a ZeroMQ endpoint like tcp://HOST:PORT, got {endpoint!r}: {problem}",
            )
    heights = config.data.train_heights_m
    if config.data.dataset == "synthetic" and config.data.interaction not in (
        "punching",
        "kicking",
    ):
        raise ConfigError(
            "data.interaction",
            f"the synthetic set has punching and kicking only, got {config.data.interaction!r}",
        )
    if config.data.dataset == "synthetic" and config.data.test_height_m in heights:
        raise ConfigError(
            "data.test_height_m",
            f"{config.data.test_height_m} m is also a training height; the replayed attack"
            " must be one the model did not train on",
        )
    if config.data.dataset == "synthetic" and not min(heights) < config.data.test_height_m < max(
        heights
    ):
        raise ConfigError(
            "data.test_height_m",
            f"must lie between the training heights {min(heights)}..{max(heights)} m"
            " (the paper's interpolation test)",
        )


def build_config(raw: Mapping[str, Any], source: Path | None = None) -> LaunchConfig:
    """Validate plain data (as read from TOML) into a :class:`LaunchConfig`.

    Raises:
        ConfigError: an unknown section or key, a wrong type, a value out of range.
    """
    if not isinstance(raw, Mapping):
        raise ConfigError("", f"a launch config is a table of sections, got {type(raw).__name__}")
    sections: dict[str, Any] = {}
    for name, table in raw.items():
        if name not in SECTIONS and not isinstance(table, Mapping):
            owners = [
                f"[{s}]"
                for s, kind in SECTIONS.items()
                if name in {f.name for f in dataclasses.fields(kind)}
            ]
            hint = f" ({name} is a key of {' and '.join(owners)})" if owners else ""
            raise ConfigError(
                name,
                "a top-level key outside any section: every key belongs under a [section]"
                f" header{hint}; sections: {', '.join(SECTIONS)}",
            )
        if name not in SECTIONS:
            raise ConfigError(name, f"unknown section; known sections: {', '.join(SECTIONS)}")
        if not isinstance(table, Mapping):
            raise ConfigError(name, f"expected a table [{name}], got {_type_name(table)}")
        fields = {f.name: f for f in dataclasses.fields(SECTIONS[name])}
        values = {}
        for key, value in table.items():
            if key not in fields:
                raise ConfigError(
                    f"{name}.{key}", f"unknown key; keys of [{name}]: {', '.join(fields)}"
                )
            values[key] = _check_value(f"{name}.{key}", value, fields[key])
        sections[name] = SECTIONS[name](**values)
    config = LaunchConfig(**sections, source=source)
    _check_consistency(config)
    return config


def parse_override(text: str) -> tuple[str, str, Any]:
    """``"section.key=VALUE"`` -> ``(section, key, value)``; VALUE read as TOML, else a string.

    Raises:
        ConfigError: not of the form ``section.key=VALUE``.
    """
    dotted, sep, value_text = text.partition("=")
    dotted = dotted.strip()
    section, dot, key = dotted.partition(".")
    if not sep or not dot or not section or not key or "." in key:
        raise ConfigError(dotted or text, f"an override is section.key=VALUE, got {text!r}")
    try:
        value = tomllib.loads(f"v = {value_text.strip()}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError):
        value = value_text.strip()
    return section, key, value


def apply_overrides(
    raw: Mapping[str, Any],
    overrides: Iterable[str],
    values: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """A copy of ``raw`` with each ``section.key=VALUE`` override set, then each
    ``{"section.key": value}`` of ``values`` as given (checked later)."""
    merged: dict[str, Any] = {k: dict(v) if isinstance(v, Mapping) else v for k, v in raw.items()}
    settings = [parse_override(text) for text in overrides]
    for dotted, value in (values or {}).items():
        section, dot, key = dotted.partition(".")
        if not dot or not section or not key or "." in key:
            raise ConfigError(dotted, f"a key is section.key, got {dotted!r}")
        settings.append((section, key, value))
    for section, key, value in settings:
        table = merged.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(section, f"expected a table [{section}], got {_type_name(table)}")
        table[key] = value
    return merged


MAX_CONFIG_BYTES = 1024 * 1024
"""Largest launch config read [bytes] (the shipped ones are about 4 KiB)."""


def load_config(
    path: str | Path,
    overrides: Iterable[str] = (),
    values: Mapping[str, Any] | None = None,
) -> LaunchConfig:
    """Read, override and validate a launch config file.

    Args:
        path: a TOML file; ``dry_run`` or ``launch/dry_run.toml`` that does not exist
            from the working folder is looked up in :data:`LAUNCH_DIR` (the shipped ones).
        overrides: ``section.key=VALUE`` strings, applied in order.
        values: ``{"section.key": value}`` set after the overrides as they are, not read
            as TOML (e.g. paths from the command line, whose backslashes and quotes stay).

    Raises:
        ConfigError: the file is missing or not TOML, or any key is bad (named in the message).
    """
    path = Path(path)
    if not path.exists():
        # "dry_run" or "launch/dry_run.toml" from any folder: the shipped config
        shipped = LAUNCH_DIR / (path.name if path.suffix else f"{path.name}.toml")
        if shipped.exists() and str(path.parent) in (".", "launch"):
            path = shipped
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_CONFIG_BYTES + 1)
        if len(data) > MAX_CONFIG_BYTES:
            raise ConfigError("", f"launch config {path} is over {MAX_CONFIG_BYTES} bytes")
        raw = tomllib.loads(data.decode("utf-8"))
    except FileNotFoundError:
        shipped = ", ".join(sorted(p.name for p in LAUNCH_DIR.glob("*.toml")))
        raise ConfigError(
            "", f"launch config {path} not found (shipped configs: {shipped})"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError("", f"cannot read launch config {path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("", f"launch config {path} is not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(
            "", f"launch config {path} nests tables or arrays too deeply to read"
        ) from None
    overrides = list(overrides)
    try:
        return build_config(apply_overrides(raw, overrides, values), source=path)
    except ConfigError as exc:
        raise ConfigError(
            exc.key, f"{exc.message} ({_origin(exc.key, path, overrides, values)})"
        ) from None


def _origin(key: str, path: Path, overrides: list[str], values: Mapping[str, Any] | None) -> str:
    """Where the bad value of ``key`` came from: the last ``--set`` of it, the command
    line, or the file and the overrides it may clash with (``key`` may carry an index,
    ``data.train_heights_m[2]``)."""
    dotted = key.partition("[")[0]
    if values and dotted in values:
        return "from the command line"
    for text in reversed(overrides):
        if text.partition("=")[0].strip() == dotted:
            return f"from --set {text}"
    if overrides:  # a rule between keys: the file's value may clash with an override
        return f"in {path} with " + ", ".join(f"--set {text}" for text in overrides)
    return f"in {path}"
