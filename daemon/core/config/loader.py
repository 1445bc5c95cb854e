"""Reading a configuration file into `AppConfig`, with errors that name the key path.

Every problem is reported at once, each as `key.path: what is wrong (got <value>); expected <what>`, and an
unknown key comes with a did-you-mean. YAML duplicate keys are errors too (PyYAML would silently keep the
last one), and so are keys that are not strings.

The document is checked against the input limits (`daemon.core.limits`, docs/limits.md) on its event stream,
before any object is built from it: file size, nesting depth, nodes with every alias expanded (an alias bomb
is refused after a few hundred events, not after building gigabytes), and integer length.
"""

from __future__ import annotations

import difflib
import reprlib
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails

from daemon.core.config.schema import AppConfig
from daemon.core.errors import ConfigError, ConfigIssue
from daemon.core.limits import (
    MAX_CONFIG_BYTES,
    MAX_INT_DIGITS,
    MAX_NESTING,
    MAX_YAML_NODES,
    LimitError,
    integer_too_long,
)

_INT_TAG = "tag:yaml.org,2002:int"
MAX_ISSUES = 50
"""Errors listed for one file; beyond them a count (a file of 10,000 unknown keys gives 51 lines, not 10,000)."""
_BaseLoader: type[yaml.SafeLoader] = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's parser when built


class _StrictLoader(_BaseLoader):  # type: ignore[valid-type,misc]  # a class chosen at import time
    """SafeLoader that refuses duplicate mapping keys and keys that are not strings."""


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    mapping: dict[Any, Any] = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if not isinstance(key, str):
            raise yaml.constructor.ConstructorError(
                "while reading a mapping", node.start_mark,
                f"found a key that is a {_yaml_kind(key)}; every key is a string", key_node.start_mark)
        if key in mapping:
            raise yaml.constructor.ConstructorError(
                "while reading a mapping", node.start_mark, f"found duplicate key {key!r}", key_node.start_mark)
        mapping[key] = loader.construct_object(value_node, deep=deep)
    return mapping


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def load_config(path: str | Path) -> AppConfig:
    """Load and validate a configuration file; raise `ConfigError` listing every problem."""
    path = Path(path)
    try:
        if path.stat().st_size > MAX_CONFIG_BYTES:
            raise ConfigError(str(path), [ConfigIssue("", f"the file has {path.stat().st_size:,} bytes, more than "
                                                         f"the {MAX_CONFIG_BYTES:,} a configuration may have")])
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(str(path), [ConfigIssue("", "file not found")]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), [ConfigIssue("", f"cannot read the file: {exc}")]) from None
    return parse_config(text, source=str(path), base_dir=path.resolve().parent)


def parse_config(text: str, *, source: str = "<string>", base_dir: Path | None = None) -> AppConfig:
    """Validate YAML text; relative paths in it are resolved against `base_dir`."""
    if len(text) > MAX_CONFIG_BYTES:
        raise ConfigError(source, [ConfigIssue("", f"the text has {len(text):,} characters, more than the "
                                                   f"{MAX_CONFIG_BYTES:,} a configuration may have")])
    try:
        check_yaml_limits(text)
        data = yaml.load(text, Loader=_StrictLoader)
    except LimitError as exc:
        raise ConfigError(source, [ConfigIssue("", str(exc))]) from None
    except yaml.YAMLError as exc:
        raise ConfigError(source, [ConfigIssue("", _describe_yaml_error(exc))]) from None
    except (ValueError, TypeError, AttributeError, OverflowError, LookupError) as exc:
        # PyYAML's constructors raise these for an explicitly tagged value they cannot build (`!!int "x"`,
        # `!!timestamp "y"`): the document's fault, reported as such.
        raise ConfigError(source, [ConfigIssue("", f"a tagged YAML value cannot be read: {exc}")]) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(source, [ConfigIssue("", "expected a mapping of sections at the top, got "
                                                   f"{type(data).__name__}")])
    try:
        return AppConfig.model_validate(data, context={"base_dir": base_dir})
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        issues = [_issue(error, data) for error in errors[:MAX_ISSUES]]
        if len(errors) > MAX_ISSUES:
            issues.append(ConfigIssue("", f"... and {len(errors) - MAX_ISSUES} more errors"))
        raise ConfigError(source, issues) from None


def check_yaml_limits(text: str) -> None:
    """Walk the YAML event stream (no objects built) and raise LimitError, naming the line, for a document
    nested deeper than MAX_NESTING, larger than MAX_YAML_NODES with every alias expanded, or holding an integer
    longer than MAX_INT_DIGITS. yaml.YAMLError for text that is not YAML."""
    sizes: dict[str, int] = {}  # anchor -> expanded nodes of the anchored node
    stack: list[list[Any]] = [[None, 0]]  # per open collection: its anchor, its expanded nodes so far
    total = 0
    for event in yaml.parse(text, Loader=_StrictLoader):
        line = event.start_mark.line + 1 if event.start_mark is not None else 0
        if isinstance(event, yaml.CollectionStartEvent):
            if len(stack) > MAX_NESTING:
                raise LimitError(f"line {line}: nested more than {MAX_NESTING} levels deep")
            stack.append([event.anchor, 1])
            continue
        if isinstance(event, yaml.CollectionEndEvent):
            anchor, count = stack.pop()
            if anchor is not None:
                sizes[anchor] = count
            stack[-1][1] += count
        elif isinstance(event, yaml.ScalarEvent):
            if (event.implicit[0] or event.tag == _INT_TAG) and integer_too_long(event.value.strip()):
                raise LimitError(f"line {line}: an integer of {len(event.value)} characters; at most "
                                 f"{MAX_INT_DIGITS} digits are accepted")
            if event.anchor is not None:
                sizes[event.anchor] = 1
            stack[-1][1] += 1
        elif isinstance(event, yaml.AliasEvent):
            stack[-1][1] += sizes.get(event.anchor or "", 1)
        else:
            continue
        total = sum(count for _, count in stack)
        if total > MAX_YAML_NODES:
            raise LimitError(f"line {line}: more than {MAX_YAML_NODES:,} values with every alias expanded "
                             f"(aliases may repeat a value, but not multiply the document)")


def _yaml_kind(value: Any) -> str:
    return {list: "list", dict: "mapping", type(None): "null"}.get(type(value), type(value).__name__)


def _describe_yaml_error(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc)
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return f"YAML syntax error: {where}{problem}"


def _issue(error: ErrorDetails, data: Any) -> ConfigIssue:
    loc = _document_loc(error["loc"], data)
    path = _format_path(loc)
    kind = error["type"]
    value = error.get("input")
    if kind == "extra_forbidden" and loc:
        known = _known_keys(loc[:-1])
        hint = difflib.get_close_matches(str(loc[-1]), known, n=1, cutoff=0.6)
        message = "unknown key"
        if hint:
            message += f"; did you mean '{hint[0]}'?"
        if known:
            message += " Expected one of: " + ", ".join(sorted(known))
        return ConfigIssue(path, message)
    if kind == "missing":
        return ConfigIssue(path, "required key is missing")
    message = error["msg"]
    if message.startswith("Value error, "):
        message = message[len("Value error, "):]
    message = f"{message[:1].lower()}{message[1:]}"
    if isinstance(value, dict):  # a check across a whole section: its message names the keys
        return ConfigIssue(path, message)
    return ConfigIssue(path, f"{message} (got {_short(value)})")


def _format_path(loc: tuple[Any, ...]) -> str:
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def _document_loc(loc: tuple[Any, ...], data: Any) -> tuple[Any, ...]:
    """The parts of a pydantic location that are keys or indices of the document. Pydantic inserts the names of
    union branches and validators ("float", "function-after[...]"); a part is one of ours when the document has
    it there (so a user's key that looks like such a name, `sensor[`, is still reported under its own name)."""
    out = []
    for i, part in enumerate(loc):
        if _has(data, part):
            out.append(part)
            data = data[part]
        elif i == len(loc) - 1 and isinstance(part, str) and not _is_internal_loc(part):
            out.append(part)  # a key that is missing from the document (a required key)
    return tuple(out)


def _has(data: Any, part: Any) -> bool:
    if isinstance(data, dict):
        return part in data
    return isinstance(data, (list, tuple)) and isinstance(part, int) and 0 <= part < len(data)


def _is_internal_loc(part: Any) -> bool:
    # pydantic inserts union/tagged-union branch names ("float", "function-after[...]") into locations.
    return isinstance(part, str) and ("[" in part or part in {"float", "int", "str", "bool", "none", "tuple"})


def _known_keys(loc: tuple[Any, ...]) -> list[str]:
    """The keys allowed at a location, walking the schema (dict entries and list items are skipped over)."""
    model: type[BaseModel] | None = AppConfig
    for part in loc:
        if isinstance(part, int):
            continue
        if model is None:
            return []
        field = model.model_fields.get(_field_name(model, str(part)))
        if field is None:
            continue  # a dict key such as a sensor name: stay on the value's model
        model = _model_of(field.annotation)
    if model is None:
        return []
    return [field.alias or name for name, field in model.model_fields.items()]


def _field_name(model: type[BaseModel], key: str) -> str:
    for name, field in model.model_fields.items():
        if (field.alias or name) == key:
            return name
    return key


def _model_of(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()):
        found = _model_of(arg)
        if found is not None:
            return found
    return None


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxdict, _REPR.maxstring, _REPR.maxother, _REPR.maxlong = 2, 4, 4, 40, 40, 24


def _short(value: Any) -> str:
    """A short repr that never builds the whole of a large value (shared alias targets, long strings)."""
    text = _REPR.repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def dump_config(config: AppConfig) -> str:
    """The effective configuration as YAML, with the same keys (and degrees) as the file."""
    data = config.model_dump(mode="json", by_alias=True)
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False)
