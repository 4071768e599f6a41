"""Sensor conditions written as one string, as a study names them: 'kinect_v1@2:shadows=off'."""

from __future__ import annotations

import json

from simloc.errors import ParameterError


def parse_sensor_spec(spec: str) -> tuple[str, dict]:
    """Parse `NAME[@NOISE_SCALE][:EFFECT=off,...][,near][,profile=PATH]` into (name, params).

    'kinect_v1@2:shadows=off,grazing=off' -> ('kinect_v1', {'noise_scale': 2.0,
    'off': ['shadows', 'grazing']}). An effect set to 'on' is simply not switched off;
    the word 'near' asks for near mode ({'near_mode': True}); 'profile=PATH' (also written
    'kinect_v1@profile=PATH') names a sensor profile ({'profile': 'PATH'}, simloc.sensors.profile),
    which is not a model parameter: the caller reads it. PATH holds no ',' or ':'.
    """
    name, _, rest = spec.partition(":")
    name, _, scale = name.partition("@")
    params: dict = {}
    if scale.startswith("profile="):
        rest, scale = scale + ("," + rest if rest else ""), ""
    if scale:
        try:
            params["noise_scale"] = float(scale)
        except ValueError:
            raise ParameterError(f"sensor spec {spec!r}: noise scale {scale!r} is not a number") from None
    off = []
    for item in filter(None, rest.replace(":", ",").split(",")):
        if item == "near":
            params["near_mode"] = True
            continue
        effect, _, state = item.partition("=")
        if effect == "profile":
            if not state:
                raise ParameterError(f"sensor spec {spec!r}: profile= needs a path to a sensor profile JSON")
            params["profile"] = state
            continue
        if state not in ("off", "on"):
            raise ParameterError(f"sensor spec {spec!r}: expected EFFECT=off or EFFECT=on, got {item!r}")
        if state == "off":
            off.append(effect)
    if off:
        params["off"] = off
    return name, params


def format_sensor_spec(name: str, params: dict) -> str:
    """The inverse of parse_sensor_spec for noise_scale, off, near and profile (other parameters are dropped)."""
    out = name
    if "noise_scale" in params:
        out += f"@{params['noise_scale']:g}"
    items = [f"{e}=off" for e in params.get("off", [])] + (["near"] if params.get("near_mode") else [])
    items += [f"profile={params['profile']}"] if params.get("profile") else []
    if items:
        out += ":" + ",".join(items)
    return out


def parse_sensor_params(texts: list[str]) -> dict:
    """`--sensor-param KEY=VALUE` arguments -> {key: value}, values read as JSON when they parse
    ('2' -> 2, 'true' -> True, '[1, 2]' -> a list) and kept as text otherwise."""
    params: dict = {}
    for text in texts:
        key, eq, value = text.partition("=")
        if not eq or not key:
            raise ParameterError(f"--sensor-param expects KEY=VALUE, got {text!r}")
        try:
            params[key] = json.loads(value)
        except json.JSONDecodeError:
            params[key] = value
    return params
