"""Field types shared by the configuration schema.

YAML keys that end in `_deg` take degrees; the loaded objects hold radians (SI inside the code), and the
range checks of such a field are written, and reported, in degrees. Paths are resolved relative to the
directory of the file that names them.
"""

from __future__ import annotations

import ipaddress
import math
import re
from pathlib import Path
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, PlainSerializer, ValidationInfo

_LABEL = r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
_HOSTNAME = re.compile(rf"^(?=.{{1,253}}$)({_LABEL})(\.{_LABEL})*$")
_ZENOH_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")


class Section(BaseModel):
    """Base of every configuration section: immutable, no unknown keys, defaults validated too."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, populate_by_name=False,
                              use_attribute_docstrings=True, allow_inf_nan=False)


def _degrees_to_radians(value: float) -> float:
    return math.radians(value)


def _radians_to_degrees(value: float) -> float:
    return round(math.degrees(value), 9)


def _resolve_path(value: Path, info: ValidationInfo) -> Path:
    base = (info.context or {}).get("base_dir")
    if base is not None and not value.is_absolute():
        value = Path(base) / value
    return value


def _check_host(value: str) -> str:
    try:
        ipaddress.ip_address(value)
        return value
    except ValueError:
        pass
    if not _HOSTNAME.match(value):
        raise ValueError("expected an IPv4/IPv6 address or a host name")
    return value


def _check_endpoint(value: str) -> str:
    if not _ZENOH_ENDPOINT.match(value):
        raise ValueError("expected a Zenoh endpoint such as 'tcp/127.0.0.1:7447'")
    return value


Radians = Annotated[float, AfterValidator(_degrees_to_radians), PlainSerializer(_radians_to_degrees, return_type=float)]
"""An angle written in degrees in YAML (key `..._deg`) and held in radians."""

RoadWheelAngle = Annotated[float, Field(ge=-89.0, le=89.0), AfterValidator(_degrees_to_radians),
                           PlainSerializer(_radians_to_degrees, return_type=float)]
"""One road-wheel steering angle written in degrees (within +-89) and held in radians."""

Bearing = Annotated[float, Field(ge=-180.0, le=180.0), AfterValidator(_degrees_to_radians),
                   PlainSerializer(_radians_to_degrees, return_type=float)]
"""A direction written in degrees (within +-180, counter-clockwise positive) and held in radians."""

ConfigPath = Annotated[Path, AfterValidator(_resolve_path), PlainSerializer(str, return_type=str)]
Host = Annotated[str, AfterValidator(_check_host)]
Port = Annotated[int, Field(ge=1, le=65535)]
ZenohEndpoint = Annotated[str, AfterValidator(_check_endpoint)]
Metres = float
Seconds = float


def degrees(default: float, *, alias: str, ge: float | None = None, le: float | None = None,
            gt: float | None = None, lt: float | None = None) -> Any:
    """A `Radians` field whose YAML key is `alias` (in degrees) and whose bounds are in degrees."""
    return Field(default, alias=alias, ge=ge, le=le, gt=gt, lt=lt)
