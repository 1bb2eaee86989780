"""Loading YAML documents into pydantic models with errors a user can act on.

Every configuration file in mmsense (campaign configs, scenario files, instrument limit
tables) goes through :func:`read_yaml` and :func:`validate_model` (together
:func:`load_yaml_model`). A bad file produces one :class:`ConfigError` listing every problem,
each naming the file, the key path (``plan.scan.step_deg``), what was expected and the
offending value (shortened), instead of a traceback from deep inside pydantic or PyYAML.

Whatever a file contains, reading it is bounded before a model sees it:

* only a regular file is read (not a directory, device or FIFO such as ``/dev/zero``), and at
  most :data:`MAX_DOCUMENT_BYTES` of it;
* the YAML loader refuses duplicate keys, keys that are not text, tags other than plain
  scalars, lists and mappings (``!!binary``, ``!!timestamp``, ``!!set``, ...) and nesting
  deeper than :data:`MAX_DEPTH` (it would otherwise recurse without bound);
* the loaded document is walked once, iteratively, with YAML aliases expanded: more than
  :data:`MAX_NODES` values (an alias "billion laughs" bomb of a few hundred bytes), a cycle,
  a string longer than :data:`MAX_STRING_CHARS`, control characters, lone surrogates or an
  integer beyond 64 bits are problems with their key path;
* numbers are numbers: ``true`` is not an angle (pydantic would take it as 1).

Values quoted in messages are shortened (:func:`short_repr`), and at most
:data:`MAX_PROBLEMS_SHOWN` problems are listed, so an error message stays small.

This module sits in ``instruments`` because it is the bottom layer: ``acquisition``,
``processing`` and ``sims`` may all import it.
"""

from __future__ import annotations

import re
import reprlib
import stat
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, NoReturn, TypeVar, Union

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError
from yaml.composer import Composer
from yaml.constructor import ConstructorError, SafeConstructor
from yaml.resolver import Resolver

M = TypeVar("M", bound=BaseModel)

#: Largest file read as a config (256 KiB; the shipped configs and scenarios are 2-4 kB).
MAX_DOCUMENT_BYTES = 1 << 18
#: Deepest nesting of lists and mappings (the shipped documents nest 5 levels).
MAX_DEPTH = 32
#: Most values in one document, YAML aliases expanded (a shipped one has about 400; this many
#: parse in about a second).
MAX_NODES = 50_000
#: Longest string value or key.
MAX_STRING_CHARS = 10_000
#: Integers must fit in a signed 64-bit word.
MAX_ABS_INT = 2**63 - 1
#: Problems listed in a ConfigError message (all are kept in ``ConfigError.problems``).
MAX_PROBLEMS_SHOWN = 30
#: Characters of a quoted value and of a message in a rendered problem.
MAX_VALUE_CHARS = 80
MAX_MESSAGE_CHARS = 400

_CONTROL = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f\ud800-\udfff]")
_PLAIN_KEY = re.compile(r"^[A-Za-z0-9_-]{1,40}$")

_repr = reprlib.Repr()
_repr.maxstring = MAX_VALUE_CHARS
_repr.maxother = MAX_VALUE_CHARS
_repr.maxlong = 40
_repr.maxlevel = 3
_repr.maxlist = _repr.maxtuple = _repr.maxdict = _repr.maxset = 6


def short_repr(value: Any, limit: int = MAX_VALUE_CHARS) -> str:
    """``repr(value)`` in at most about ``limit`` characters, in bounded time and memory
    (nested and long values are elided with ``...``), never raising."""
    try:
        text = _repr.repr(value)
    except Exception:  # a value whose repr fails must not hide the real problem
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _shorten(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


# ----------------------------------------------------------------------------- models


def _accepts_bool(tp: Any) -> bool:
    if tp is bool or tp is Any or tp is object:
        return True
    origin = typing.get_origin(tp)
    if origin is Annotated:
        return _accepts_bool(typing.get_args(tp)[0])
    if origin is Literal:
        return any(isinstance(a, bool) for a in typing.get_args(tp))
    if origin is Union or origin is types.UnionType:
        return any(_accepts_bool(a) for a in typing.get_args(tp))
    return False


def _bool_as_number(tp: Any, value: Any) -> bool:
    """True if ``value`` holds a bool where annotation ``tp`` expects a number."""
    origin = typing.get_origin(tp)
    if origin is Annotated:
        return _bool_as_number(typing.get_args(tp)[0], value)
    if isinstance(value, bool):
        return not _accepts_bool(tp) and _expects_number(tp)
    if origin is Union or origin is types.UnionType:
        return any(_bool_as_number(a, value) for a in typing.get_args(tp))
    if isinstance(value, list | tuple) and origin in (list, tuple):
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            return any(_bool_as_number(a, v) for a, v in zip(args, value, strict=False))
        return bool(args) and any(_bool_as_number(args[0], v) for v in value)
    if isinstance(value, Mapping) and origin is dict:
        args = typing.get_args(tp)
        return len(args) == 2 and any(_bool_as_number(args[1], v) for v in value.values())
    return False


def _expects_number(tp: Any) -> bool:
    if tp in (int, float):
        return True
    origin = typing.get_origin(tp)
    if origin is Annotated:
        return _expects_number(typing.get_args(tp)[0])
    if origin is Literal:
        return any(isinstance(a, int | float) for a in typing.get_args(tp))
    if origin is Union or origin is types.UnionType:
        return any(_expects_number(a) for a in typing.get_args(tp))
    return False


class StrictModel(BaseModel):
    """Base of every config model: unknown keys are errors, values are validated on assignment,
    numbers must be finite, and ``true``/``false`` is not accepted where a number is expected
    (pydantic alone would read ``true`` metres as 1 m)."""

    model_config = ConfigDict(
        extra="forbid", validate_assignment=True, frozen=False, allow_inf_nan=False
    )

    @model_validator(mode="wrap")
    @classmethod
    def _no_bool_as_number(cls, data: Any, handler: Any) -> Any:
        if isinstance(data, Mapping):
            bad = [
                InitErrorDetails(
                    type=PydanticCustomError(
                        "bool_as_number", "expected a number, not true/false (a YAML boolean)"
                    ),
                    loc=(key,),
                    input=data[key],
                )
                for key, field in cls.model_fields.items()
                if key in data and _bool_as_number(field.annotation, data[key])
            ]
            if bad:  # the model's own checks would take true for 1: report these first
                raise ValidationError.from_exception_data(cls.__name__, bad)
        return handler(data)


# ----------------------------------------------------------------------------- problems


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a configuration document."""

    path: str  # dotted key path, e.g. "instruments.lo_tx.max_power_dbm"; "" for the document
    message: str
    value: Any = None
    has_value: bool = False

    def render(self) -> str:
        where = self.path or "(document)"
        message = _shorten(" ".join(self.message.split()), MAX_MESSAGE_CHARS)  # one line
        if self.has_value:
            return f"{where}: {message} (got {short_repr(self.value)})"
        return f"{where}: {message}"


class ConfigError(ValueError):
    """A configuration document is invalid. ``problems`` lists every problem found."""

    def __init__(self, source: str, problems: Iterable[Problem]):
        self.source = source
        self.problems = list(problems)
        lines = [f"{source}: {len(self.problems)} problem(s):"]
        lines += [f"  {source}: {p.render()}" for p in self.problems[:MAX_PROBLEMS_SHOWN]]
        if len(self.problems) > MAX_PROBLEMS_SHOWN:
            hidden = len(self.problems) - MAX_PROBLEMS_SHOWN
            lines.append(f"  {source}: (and {hidden} more problems)")
        super().__init__("\n".join(lines))


def _key(part: Any) -> str:
    text = str(part)
    return text if _PLAIN_KEY.match(text) else short_repr(text, 42)


def key_path(loc: Iterable[str | int]) -> str:
    """Render a pydantic ``loc`` tuple as a dotted key path with ``[i]`` for list indices."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + _key(part)
    return out


def _clean_loc(loc: tuple[Any, ...]) -> tuple[Any, ...]:
    # Discriminated unions insert the tag and function validators insert names like
    # "function-after[...]" into loc; neither is a key the user wrote. Union tags in mmsense
    # models are written in brackets ("[line]") so that this drops them too.
    return tuple(
        p for p in loc if not (isinstance(p, str) and ("[" in p or p.startswith("function-")))
    )


def problems_from_validation_error(err: ValidationError, prefix: str = "") -> list[Problem]:
    """Turn a pydantic ValidationError into user-facing problems, one per error."""
    problems = []
    for e in err.errors(include_url=False):
        loc = _clean_loc(tuple(e.get("loc", ())))
        path = key_path(loc)
        if prefix:
            path = f"{prefix}.{path}" if path else prefix
        msg = e.get("msg", "invalid")
        if e.get("type") == "extra_forbidden":
            msg = "unknown key (not allowed here; check spelling)"
        elif e.get("type") == "missing":
            msg = "required key is missing"
        msg = msg.removeprefix("Value error, ")
        has_value = e.get("type") != "missing" and "input" in e
        value = e.get("input") if has_value else None
        if isinstance(value, Mapping | list) and e.get("type") != "extra_forbidden":
            has_value = False  # a whole sub-document is not a useful "value"
        problems.append(Problem(path, msg, value, has_value))
    return problems


# ----------------------------------------------------------------------------- documents


def document_problems(data: Any, limit: int = MAX_PROBLEMS_SHOWN) -> list[Problem]:
    """Problems of a parsed document as plain data, found in one iterative walk.

    The walk expands shared references (YAML aliases) as a model would, so it stops at
    :data:`MAX_NODES` values or :data:`MAX_DEPTH` levels (a cycle) whatever the document's
    size on disk. At most ``limit`` problems are collected.
    """
    problems: list[Problem] = []
    nodes = 0
    stack: list[tuple[Any, tuple[Any, ...]]] = [(data, ())]
    while stack and len(problems) < limit:
        value, loc = stack.pop()
        nodes += 1
        if nodes > MAX_NODES:
            problems.append(
                Problem(
                    key_path(loc),
                    f"the document holds more than {MAX_NODES} values (YAML aliases "
                    "expanded); expected a smaller document",
                )
            )
            break
        if len(loc) > MAX_DEPTH:
            problems.append(
                Problem(
                    key_path(loc[:MAX_DEPTH]),
                    f"nested deeper than {MAX_DEPTH} levels (or a YAML alias refers to "
                    "itself); expected a flatter document",
                )
            )
            break
        if isinstance(value, Mapping):
            children = []
            for k, v in value.items():
                if not isinstance(k, str):
                    problems.append(
                        Problem(key_path(loc), "a key is not text; expected key names", k, True)
                    )
                    continue
                problems += _string_problems(loc, k, key=True)
                children.append((v, (*loc, k)))
            stack.extend(reversed(children))
        elif isinstance(value, list | tuple):
            stack.extend((v, (*loc, i)) for i, v in reversed(list(enumerate(value))))
        elif isinstance(value, str):
            problems += _string_problems(loc, value)
        elif isinstance(value, bool) or value is None or isinstance(value, float):
            pass
        elif isinstance(value, int):
            if abs(value) > MAX_ABS_INT:
                problems.append(
                    Problem(
                        key_path(loc),
                        "integer out of range; expected a value that fits in 64 bits",
                        value,
                        True,
                    )
                )
        else:
            problems.append(
                Problem(
                    key_path(loc),
                    f"a {type(value).__name__} value is not allowed; expected text, a number, "
                    "true/false, a list or a mapping",
                    value,
                    True,
                )
            )
    return problems[:limit]


def _string_problems(loc: tuple[Any, ...], text: str, *, key: bool = False) -> list[Problem]:
    what = "key" if key else "text"
    if len(text) > MAX_STRING_CHARS:
        return [
            Problem(
                key_path(loc),
                f"{what} of {len(text)} characters; expected at most {MAX_STRING_CHARS}",
                text,
                True,
            )
        ]
    bad = _CONTROL.search(text)
    if bad:
        return [
            Problem(
                key_path(loc),
                f"{what} contains the control character U+{ord(bad.group()):04X}; expected "
                "printable text",
                text,
                True,
            )
        ]
    return []


_REFUSED_TAGS = ("binary", "timestamp", "omap", "pairs", "set")


if yaml.__with_libyaml__:
    from yaml._yaml import CParser

    class _Loader(Composer, SafeConstructor, Resolver, CParser):
        """libyaml's scanner and parser (six times faster than PyYAML's own, and it bounds
        flow nesting) under PyYAML's composer and safe constructor, which this module
        restricts."""

        def __init__(self, stream: str):
            CParser.__init__(self, stream)
            Composer.__init__(self)
            SafeConstructor.__init__(self)
            Resolver.__init__(self)

else:  # pragma: no cover - PyYAML built without libyaml
    _Loader = yaml.SafeLoader  # type: ignore[misc,assignment]


class _ConfigLoader(_Loader):
    """A safe YAML loader restricted to what a config needs (see the module docstring)."""

    def __init__(self, stream: str):
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        self._depth += 1
        self._nodes += 1  # an alias counts once here; document_problems expands them
        try:
            if self._nodes > MAX_NODES:
                self._refuse(
                    f"the document holds more than {MAX_NODES} values; expected a smaller one"
                )
            if self._depth > MAX_DEPTH:
                self._refuse(f"nested deeper than {MAX_DEPTH} levels; expected a flatter document")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def _refuse(self, problem: str) -> NoReturn:
        """Stop composing: a YAML error at the present event, saying what is too large."""
        raise yaml.composer.ComposerError(None, None, problem, self.peek_event().start_mark)

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):
            seen: dict[str, Any] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                if not isinstance(key, str):
                    raise ConstructorError(
                        None,
                        None,
                        f"the key {short_repr(key)} is not text; expected key names",
                        key_node.start_mark,
                    )
                if key in seen:
                    first = seen[key]
                    raise ConstructorError(
                        None,
                        None,
                        f"duplicate key {short_repr(key)} (first at line {first.line + 1}); "
                        "expected each key once",
                        key_node.start_mark,
                    )
                seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep)

    def _refuse_tag(self, node: Any) -> Any:
        raise ConstructorError(
            None,
            None,
            f"the YAML tag {node.tag!r} is not allowed; expected text, numbers, true/false, "
            "lists and mappings",
            node.start_mark,
        )

    def _number(self, node: Any) -> Any:
        if len(node.value) > 100:
            raise ConstructorError(
                None, None, "a number of more than 100 characters", node.start_mark
            )
        try:
            if node.tag.endswith(":int"):
                return SafeConstructor.construct_yaml_int(self, node)
            return SafeConstructor.construct_yaml_float(self, node)
        except (ValueError, OverflowError):
            raise ConstructorError(
                None, None, f"{short_repr(node.value)} is not a number", node.start_mark
            ) from None


for _tag in _REFUSED_TAGS:
    _ConfigLoader.add_constructor(f"tag:yaml.org,2002:{_tag}", _ConfigLoader._refuse_tag)
_ConfigLoader.add_constructor("tag:yaml.org,2002:int", _ConfigLoader._number)
_ConfigLoader.add_constructor("tag:yaml.org,2002:float", _ConfigLoader._number)
# dates stay text (a name like 2026-01-01 is not a timestamp), as does a bare "="
_ConfigLoader.yaml_implicit_resolvers = {
    first: [
        (tag, regexp)
        for tag, regexp in resolvers
        if tag not in ("tag:yaml.org,2002:timestamp", "tag:yaml.org,2002:value")
    ]
    for first, resolvers in Resolver.yaml_implicit_resolvers.items()
}


def parse_yaml(text: str, source: str) -> Any:
    """Parse one YAML document with the restricted loader; check it with
    :func:`document_problems`. Errors name ``source``, and the line and column."""
    if len(text) > MAX_DOCUMENT_BYTES:
        raise ConfigError(
            source,
            [
                Problem(
                    "", f"document of {len(text)} characters; expected at most {MAX_DOCUMENT_BYTES}"
                )
            ],
        )
    try:
        data = yaml.load(text, Loader=_ConfigLoader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(
            source, [Problem("", f"invalid YAML: {where}{_shorten(problem, MAX_MESSAGE_CHARS)}")]
        ) from None
    except RecursionError:  # defence in depth: the composer bounds nesting already
        raise ConfigError(
            source, [Problem("", f"invalid YAML: nested deeper than {MAX_DEPTH} levels")]
        ) from None
    problems = document_problems(data)
    if problems:
        raise ConfigError(source, problems)
    return data


def read_yaml(path: str | Path) -> Any:
    """Read one YAML document from a regular file of at most :data:`MAX_DOCUMENT_BYTES`;
    errors name the file (and the line and column)."""
    p = Path(path)
    source = str(p)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise ConfigError(source, [Problem("", "file not found")]) from None
    except (OSError, ValueError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc)
        raise ConfigError(source, [Problem("", f"cannot read file: {reason}")]) from None
    if stat.S_ISDIR(st.st_mode):
        raise ConfigError(source, [Problem("", "is a directory; expected a YAML file")])
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(
            source,
            [Problem("", "not a regular file (a device, FIFO or socket); expected a YAML file")],
        )
    too_big = Problem(
        "", f"file larger than {MAX_DOCUMENT_BYTES} bytes; expected a config of at most that"
    )
    if st.st_size > MAX_DOCUMENT_BYTES:
        raise ConfigError(source, [too_big])
    try:
        with p.open("rb") as f:
            raw = f.read(MAX_DOCUMENT_BYTES + 1)
    except OSError as exc:
        raise ConfigError(source, [Problem("", f"cannot read file: {exc.strerror}")]) from None
    if len(raw) > MAX_DOCUMENT_BYTES:
        raise ConfigError(source, [too_big])
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            source, [Problem("", f"not UTF-8 text (invalid byte at offset {exc.start})")]
        ) from None
    return parse_yaml(text, source)


def validate_model(model: type[M], data: Any, source: str) -> M:
    """Validate already-parsed data against ``model``; raise ConfigError naming ``source``."""
    if not isinstance(data, Mapping):
        kind = "empty" if data is None else type(data).__name__
        raise ConfigError(source, [Problem("", f"expected a mapping of keys, got {kind}")])
    problems = document_problems(data)
    if problems:
        raise ConfigError(source, problems)
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(source, problems_from_validation_error(err)) from None


def load_yaml_model(path: str | Path, model: type[M]) -> M:
    """Load ``path`` (YAML) into ``model``, raising one ConfigError that lists every problem."""
    return validate_model(model, read_yaml(path), str(path))
