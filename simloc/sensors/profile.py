"""Sensor profiles: a sensor model's parameters fitted to a real sensor, as one JSON file
(`simloc calibrate --recording` writes it; `--sensor-profile PROFILE.json` reads it in
`simloc render` and `simloc degrade`, and a study condition names it as `kinect_v1:profile=PATH`).

    {"format": "simloc-sensor-profile/1", "sensor": "kinect_v1",
     "params": {"distortion_sd": 0.0012, ...},      # KinectV1Params fields; the rest keep defaults
                                                    # (a relative hole_map is a file beside the profile)
     "source": {...}, "measured": {...}}            # what it was fitted on, and how well (free form)
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from simloc.errors import ParameterError, SimlocError
from simloc.format.atomic import atomic_write_json
from simloc.sensors.base import get_sensor, sensor_names

PROFILE_FORMAT = "simloc-sensor-profile/1"


class ProfileError(SimlocError, ValueError):
    """A sensor profile that is missing or malformed (the message names the file and the field)."""


def _check_value(path: Path, key: str, value) -> None:
    def ok(x) -> bool:
        return isinstance(x, (bool, str)) or (isinstance(x, (int, float)) and math.isfinite(x))

    if isinstance(value, list):
        if not all(ok(x) for x in value):
            raise ProfileError(f"{path}: field params.{key} must be a list of finite numbers or names, got {value!r}")
    elif not ok(value):
        raise ProfileError(f"{path}: field params.{key} must be a finite number, a bool, a name or a list, "
                           f"got {value!r}")


def read_profile(path: str | Path, sensor: str | None = None) -> tuple[str, dict]:
    """(sensor name, params) from a profile file. `sensor`, when given, must be the profile's.
    Raises ProfileError naming the file and the field for anything malformed."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ProfileError(f"{path}: sensor profile not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ProfileError(f"{path}: cannot read the sensor profile ({e})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ProfileError(f"{path}: not JSON (line {e.lineno}: {e.msg}); expected a sensor profile") from None
    if not isinstance(data, dict):
        raise ProfileError(f"{path}: expected a JSON object with format, sensor and params, got {type(data).__name__}")
    if data.get("format") != PROFILE_FORMAT:
        raise ProfileError(f"{path}: field format is {data.get('format')!r}, expected {PROFILE_FORMAT!r}")
    name = data.get("sensor")
    if not isinstance(name, str) or name not in sensor_names():
        raise ProfileError(f"{path}: field sensor is {name!r}, expected one of {', '.join(sensor_names())}")
    if sensor is not None and sensor != name:
        raise ProfileError(f"{path}: field sensor is {name!r}, but the command asks for --sensor {sensor}")
    params = data.get("params")
    if not isinstance(params, dict):
        raise ProfileError(f"{path}: field params must be an object of sensor parameters, got {params!r}")
    defaults = get_sensor(name).params()
    for key, value in params.items():
        if key not in defaults:
            raise ProfileError(f"{path}: field params.{key} is not a {name} parameter; known: "
                               f"{', '.join(sorted(defaults))}")
        _check_value(path, key, value)
    params = dict(params)
    if isinstance(params.get("hole_map"), str) and not Path(params["hole_map"]).is_absolute():
        params["hole_map"] = str(path.parent / params["hole_map"])  # a file beside the profile
    try:
        get_sensor(name, **params)
    except (ParameterError, ValueError) as e:
        raise ProfileError(f"{path}: field params: {e}") from None
    return name, dict(params)


def write_profile(path: str | Path, sensor: str, params: dict, source: dict, measured: dict) -> None:
    """Write a profile atomically (its params are checked first; a relative hole_map lies beside it)."""
    check = dict(params)
    if isinstance(check.get("hole_map"), str) and not Path(check["hole_map"]).is_absolute():
        check["hole_map"] = str(Path(path).parent / check["hole_map"])
    get_sensor(sensor, **check)
    atomic_write_json(Path(path), {"format": PROFILE_FORMAT, "sensor": sensor, "params": params,
                                   "source": source, "measured": measured})


def profile_params(path: str | Path | None, sensor: str, overrides: dict) -> dict:
    """The params a command runs with: the profile's (if any), then `overrides` on top."""
    if path is None:
        return dict(overrides)
    _, params = read_profile(path, sensor)
    merged = {**params, **overrides}
    if "off" in params and "off" in overrides:  # switches add up
        merged["off"] = list(dict.fromkeys(list(params["off"]) + list(overrides["off"])))
    return merged
