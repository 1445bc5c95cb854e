"""Generate docs/configuration.md from the schema: `python -m daemon.core.config.docgen > docs/configuration.md`.

Every key with its type, default and description comes from `daemon.core.config.schema`, so the reference cannot
drift from the code (a test compares the two).
"""

from __future__ import annotations

import json
import sys
from typing import Any, get_args, get_origin

from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

from daemon.core.config.loader import _model_of
from daemon.core.config.schema import AppConfig

HEADER = """# Configuration reference

Generated from `daemon/core/config/schema.py` by `make docs` (`python -m daemon.core.config.docgen`); do not edit by
hand.
One YAML file describes the car: `config/atlascar2.yaml` for the real car, `config/loopback.yaml` for tests and
the demo. Check a file with `atlascar2 check-config FILE`: it prints the effective configuration (defaults
filled in) or every error with its key path, and exits non-zero on errors. Unknown keys are errors.

Units: metres and seconds; keys ending in `_deg` take degrees (held in radians inside the program). Frames and
sign conventions: [conventions.md](conventions.md). Relative file paths are relative to the configuration file.

Beyond each key's range, a file is held to input limits (size, nesting, aliases, integer length, finite numbers)
and to bounds on what it sizes (hypotheses, nodes, grid cells, azimuth bins, list lengths): [limits.md](limits.md).
"""


def _type_name(annotation: Any) -> str:
    origin = get_origin(annotation)
    args = [a for a in get_args(annotation) if a is not type(None)]
    if origin is None:
        if isinstance(annotation, type):
            return {"float": "number", "int": "integer", "str": "string", "bool": "boolean",
                    "Path": "path"}.get(annotation.__name__, annotation.__name__)
        return str(annotation)
    name = getattr(origin, "__name__", str(origin))
    if name == "Literal":
        return " \\| ".join(f"`{a}`" for a in get_args(annotation))
    if name in ("Union", "UnionType"):
        inner = " or ".join(_type_name(a) for a in args)
        return inner + (" or empty" if len(args) < len(get_args(annotation)) else "")
    if name == "Annotated":
        return _type_name(get_args(annotation)[0])
    if name == "tuple":
        return f"list of {_type_name(args[0])}" if args else "list"
    if name == "dict":
        return f"mapping of name to {_type_name(args[1])}"
    return name


def _cell(text: str | None) -> str:
    return (text or "").replace("|", "\\|").replace("\n", " ")


def _default(field: FieldInfo, model: type[BaseModel], name: str) -> str:
    if field.default is PydanticUndefined and field.default_factory is None:
        return "required"
    value = getattr(model.model_construct(), name, None) if field.default_factory else field.default
    if isinstance(value, BaseModel):
        return "(section)"
    if value is None:
        return "empty"
    return f"`{json.dumps(value if not isinstance(value, tuple) else list(value), default=str)}`"


def _rows(model: type[BaseModel], prefix: str, out: list[str], sections: list[tuple[str, type[BaseModel]]]) -> None:
    for name, field in model.model_fields.items():
        key = field.alias or name
        path = f"{prefix}{key}"
        sub = _model_of(field.annotation)
        if sub is not None:
            if get_origin(field.annotation) is dict:
                sections.append((f"{path}.<name>", sub))
                out.append(f"| `{path}` | {_type_name(field.annotation)} | {_default(field, model, name)} | "
                           f"{_cell(field.description)} See `{path}.<name>`. |")
            else:
                sections.append((path, sub))
            continue
        out.append(f"| `{path}` | {_type_name(field.annotation)} | {_default(field, model, name)} | "
                   f"{_cell(field.description)} |")


def render() -> str:
    parts = [HEADER]
    queue: list[tuple[str, type[BaseModel]]] = [("", AppConfig)]
    while queue:
        path, model = queue.pop(0)
        rows: list[str] = []
        found: list[tuple[str, type[BaseModel]]] = []
        _rows(model, f"{path}." if path else "", rows, found)
        queue[0:0] = found
        if rows:
            title = f"`{path}`" if path else "Top level"
            doc = (model.__doc__ or "").strip().splitlines()[0] if model.__doc__ else ""
            parts.append(f"\n## {title}\n\n{doc}\n\n| key | type | default | meaning |\n|---|---|---|---|\n"
                         + "\n".join(rows) + "\n")
    return "".join(parts)


def missing_descriptions() -> list[str]:
    """Schema fields without an attribute docstring (every key must be documented)."""
    missing = []
    queue: list[tuple[str, type[BaseModel]]] = [("", AppConfig)]
    while queue:
        path, model = queue.pop()
        for name, field in model.model_fields.items():
            key = f"{path}{field.alias or name}"
            if not field.description:
                missing.append(key)
            sub = _model_of(field.annotation)
            if sub is not None:
                queue.append((key + ".", sub))
    return missing


if __name__ == "__main__":
    sys.stdout.write(render())
