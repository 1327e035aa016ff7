"""Scenario files: TOML in, validated nested dicts out, and back to TOML.

This module knows nothing physical: it checks a file against a *schema* handed to it, a dict
``{section: {key: Field}}``. The real schema lives with the physics (``qcm_jax.scenario``);
``qcm_jax/data/paper.toml`` is the paper's scenario written in it.

Every mistake in a file is reported as a :class:`ConfigError` with one line that names the file,
the line, the key, the value and what is allowed::

    paper.toml:7: road.k = "two": expected an integer in [1, 9]
    scenario.toml:3: unknown key 'vehicel' in [top level]; did you mean 'vehicle'?

Numbers follow TOML's types with two conveniences and one restriction: an integer is accepted
where a float is expected (``speed = 30``); a float is accepted where an integer is expected
only when it is exactly integral (``seeds = 4.0`` gives 4, ``seeds = 4.5`` is an error); and
``nan``/``inf``, which TOML allows, are always refused. A boolean is never a number.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from qcm_jax.errors import InputError

__all__ = [
    "ConfigError",
    "Field",
    "bundled_scenario",
    "check_value",
    "default_scenario",
    "format_scenario",
    "load_scenario",
    "merge",
    "validate_scenario",
]

KINDS = ("float", "int", "str", "bool", "float_list", "int_list", "str_list")

Schema = Mapping[str, Mapping[str, "Field"]]


class ConfigError(InputError):
    """A scenario file or an override is invalid; the message is one line."""


class _Invalid(Exception):
    """Internal: a value does not fit its field; ``reason`` completes ``key = value: ...``."""

    def __init__(self, reason: str, index: int | None = None):
        super().__init__(reason)
        self.reason = reason
        self.index = index


def _num(x: float) -> str:
    return f"{x:.12g}"


@dataclasses.dataclass(frozen=True)
class Field:
    """One setting of a scenario.

    Attributes:
        kind: ``"float"``, ``"int"``, ``"str"``, ``"bool"``, ``"float_list"``, ``"int_list"``
            or ``"str_list"``.
        default: the value when the file does not give one (lists are stored as tuples here
            and handed out as fresh lists).
        help: one line, with units, e.g. ``"sprung mass m_s, kg (Table 4)"``.
        minimum, maximum: inclusive bounds (for lists: on every element).
        gt, lt: exclusive bounds.
        choices: the allowed values, if only a few are.
    """

    kind: str
    default: Any
    help: str = ""
    minimum: float | None = None
    maximum: float | None = None
    gt: float | None = None
    lt: float | None = None
    choices: tuple | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"Field kind {self.kind!r}: expected one of {', '.join(KINDS)}")
        if self.choices is not None:
            object.__setattr__(self, "choices", tuple(self.choices))
        if self.kind.endswith("_list") and isinstance(self.default, list):
            object.__setattr__(self, "default", tuple(self.default))
        try:
            checked = self.check(self.default)
        except _Invalid as exc:
            raise ValueError(
                f"Field default {self.default!r} does not fit its own field: {exc.reason}"
            ) from None
        object.__setattr__(
            self, "default", tuple(checked) if isinstance(checked, list) else checked
        )

    @property
    def element_kind(self) -> str:
        return self.kind.removesuffix("_list")

    def describe(self) -> str:
        """What the field accepts, in words: ``"a number > 0"``, ``'one of "time", "spectral"'``."""
        noun = {
            "float": "a number",
            "int": "an integer",
            "str": "a string",
            "bool": "true or false",
        }
        if self.choices is not None:
            what = "one of " + ", ".join(_toml_value(c) for c in self.choices)
        else:
            what = noun[self.element_kind]
            bounds = self._bounds_text()
            if bounds:
                what = f"{what} {bounds}"
        if self.kind.endswith("_list"):
            return f"a list, each element {what}"
        return what

    def _bounds_text(self) -> str:
        if self.minimum is not None and self.maximum is not None:
            return f"in [{_num(self.minimum)}, {_num(self.maximum)}]"
        parts = []
        if self.minimum is not None:
            parts.append(f">= {_num(self.minimum)}")
        if self.gt is not None:
            parts.append(f"> {_num(self.gt)}")
        if self.maximum is not None:
            parts.append(f"<= {_num(self.maximum)}")
        if self.lt is not None:
            parts.append(f"< {_num(self.lt)}")
        return " and ".join(parts)

    def check(self, value: Any) -> Any:
        """The value converted to the field's type (lists as new lists); raises ``_Invalid``."""
        if not self.kind.endswith("_list"):
            return self._check_scalar(value)
        if not isinstance(value, (list, tuple)):
            raise _Invalid(f"expected a list, e.g. [1.0, 2.0] ({self.describe()})")
        if self.element_kind == "float" and self.choices is None and value \
                and set(map(type, value)) == {float}:  # the CLI's lists: checked at C speed
            values = np.asarray(value, np.float64)
            ok = np.isfinite(values)
            for bound, holds in ((self.minimum, np.greater_equal), (self.maximum, np.less_equal),
                                 (self.gt, np.greater), (self.lt, np.less)):
                if bound is not None:
                    ok &= holds(values, bound)
            if ok.all():
                return list(value)
        out = []  # element by element: also what names the first bad one
        for i, element in enumerate(value):
            try:
                out.append(self._check_scalar(element))
            except _Invalid as exc:
                raise _Invalid(exc.reason, index=i) from None
        return out

    def _check_scalar(self, value: Any) -> Any:
        kind = self.element_kind
        if getattr(value, "ndim", None) == 0 and callable(getattr(value, "item", None)):
            value = value.item()  # NumPy scalars from code that builds overrides
        if kind == "bool":
            if not isinstance(value, bool):
                raise _Invalid("expected true or false")
            return self._check_choice(value)
        if kind == "str":
            if not isinstance(value, str):
                raise _Invalid(f"expected a string ({self.describe()})")
            return self._check_choice(value)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _Invalid(f"expected {self._scalar_describe()}")
        if isinstance(value, float) and not math.isfinite(value):
            raise _Invalid(f"expected a finite number ({self._scalar_describe()})")
        if kind == "int":
            if isinstance(value, float):
                if not value.is_integer():
                    raise _Invalid(f"expected {self._scalar_describe()}")
                value = int(value)
        else:
            value = float(value)
        self._check_bounds(value)
        return self._check_choice(value)

    def _scalar_describe(self) -> str:
        return self.describe().removeprefix("a list, each element ")

    def _check_bounds(self, value: float) -> None:
        ok = (
            (self.minimum is None or value >= self.minimum)
            and (self.maximum is None or value <= self.maximum)
            and (self.gt is None or value > self.gt)
            and (self.lt is None or value < self.lt)
        )
        if not ok:
            raise _Invalid(f"expected {self._scalar_describe()}")

    def _check_choice(self, value: Any) -> Any:
        if self.choices is None or value in self.choices:
            return value
        reason = f"expected {self._scalar_describe()}"
        if isinstance(value, str):
            close = difflib.get_close_matches(value, [str(c) for c in self.choices], n=1)
            if close:
                reason += f"; did you mean {_toml_value(close[0])}?"
        raise _Invalid(reason)


# --------------------------------------------------------------------------------------------
# Line numbers: tomllib gives none, so find them in the raw text
# --------------------------------------------------------------------------------------------

_KEY_PART = r'(?:[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*"|\'[^\']*\')'
_DOTTED = rf"{_KEY_PART}(?:\s*\.\s*{_KEY_PART})*"
_HEADER_RE = re.compile(rf"^\s*\[\[?\s*({_DOTTED})\s*\]\]?")
_KEY_RE = re.compile(rf"^\s*({_DOTTED})\s*=")


def _split_dotted(dotted: str) -> tuple[str, ...]:
    parts = re.findall(_KEY_PART, dotted)
    return tuple(p[1:-1] if p[:1] in "\"'" else p for p in parts)


def _key_lines(text: str) -> dict[tuple[str, ...], int]:
    """``{(section, key): line}`` and ``{(section,): line}``, first occurrence, 1-based."""
    lines: dict[tuple[str, ...], int] = {}
    section: tuple[str, ...] = ()
    in_multiline = None
    for number, line in enumerate(text.splitlines(), start=1):
        if in_multiline is not None:
            if line.count(in_multiline) % 2 == 1:
                in_multiline = None
            continue
        header = _HEADER_RE.match(line)
        if header:
            section = _split_dotted(header.group(1))
            lines.setdefault(section, number)
        else:
            key = _KEY_RE.match(line)
            if key:
                lines.setdefault(section + _split_dotted(key.group(1)), number)
        for quote in ('"""', "'''"):
            if line.count(quote) % 2 == 1:
                in_multiline = quote
    return lines


class _Where:
    """Formats ``source:line: `` prefixes for error messages."""

    def __init__(self, source: str, lines: Mapping[tuple[str, ...], int] | None = None):
        self.source = source
        self.lines = lines or {}

    def __call__(self, *path: str) -> str:
        for n in range(len(path), 0, -1):
            if path[:n] in self.lines:
                return f"{self.source}:{self.lines[path[:n]]}: "
        return f"{self.source}: "


def _show(value: Any) -> str:
    try:
        shown = _toml_value(value)
    except TypeError:
        shown = str(value)
    return shown if len(shown) <= 60 else shown[:57] + "..."


def _did_you_mean(word: str, candidates: list[str], fmt: str) -> str:
    close = difflib.get_close_matches(word, candidates, n=1)
    return f"; did you mean {fmt.format(close[0])}?" if close else ""


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def _home_of(key: str, schema: Schema, exclude: str | None = None) -> str | None:
    for section, fields in schema.items():
        if section != exclude and key in fields:
            return section
    return None


def _check_entry(schema: Schema, section: str, key: str, value: Any, where: _Where) -> Any:
    fields = schema[section]
    if key not in fields:
        home = _home_of(key, schema, exclude=section)
        hint = f"; it belongs in [{home}]" if home else _did_you_mean(key, list(fields), "'{}'")
        raise ConfigError(f"{where(section, key)}unknown key '{key}' in [{section}]{hint}")
    try:
        return fields[key].check(value)
    except _Invalid as exc:
        name = f"{section}.{key}"
        if exc.index is not None:
            name += f"[{exc.index}]"
            value = value[exc.index]
        raise ConfigError(f"{where(section, key)}{name} = {_show(value)}: {exc.reason}") from None


def _check_tree(data: Mapping[str, Any], schema: Schema, where: _Where) -> dict[str, dict]:
    checked: dict[str, dict] = {}
    for section, entries in data.items():
        if section not in schema:
            if isinstance(entries, Mapping):
                hint = _did_you_mean(section, list(schema), "[{}]")
                raise ConfigError(f"{where(section)}unknown section [{section}]{hint}")
            home = _home_of(section, schema)
            hint = (
                f"; it belongs in [{home}]"
                if home
                else _did_you_mean(section, list(schema), "'{}'")
            )
            raise ConfigError(f"{where(section)}unknown key '{section}' in [top level]{hint}")
        if not isinstance(entries, Mapping):
            raise ConfigError(
                f"{where(section)}{section} = {_show(entries)}: expected a [{section}] table"
            )
        checked[section] = {
            key: _check_entry(schema, section, key, value, where) for key, value in entries.items()
        }
    return checked


def check_value(field: Field, value: Any, name: str) -> Any:
    """One value checked against its field, e.g. a command-line flag's.

    Raises:
        ConfigError: ``"{name} = {value}: {what is allowed}"`` on one line.
    """
    try:
        return field.check(value)
    except _Invalid as exc:
        if exc.index is not None:
            value = value[exc.index]
        raise ConfigError(f"{name} = {_show(value)}: {exc.reason}") from None


def default_scenario(schema: Schema) -> dict[str, dict[str, Any]]:
    """Every section and key of ``schema`` at its default value (lists as fresh lists)."""
    return {
        section: {
            key: list(field.default) if isinstance(field.default, tuple) else field.default
            for key, field in fields.items()
        }
        for section, fields in schema.items()
    }


def validate_scenario(
    data: Mapping[str, Any], schema: Schema, *, source: str = "scenario"
) -> dict[str, dict[str, Any]]:
    """Check an already-parsed nested dict against ``schema`` and fill in defaults.

    Raises:
        ConfigError: unknown section or key, wrong type, out of range or not a choice.
    """
    values = default_scenario(schema)
    for section, entries in _check_tree(data, schema, _Where(source)).items():
        values[section].update(entries)
    return values


def load_scenario(path: str | Path, schema: Schema) -> dict[str, dict[str, Any]]:
    """Read a TOML scenario, check it against ``schema`` and fill in defaults.

    Args:
        path: the TOML file.
        schema: ``{section: {key: Field}}``.

    Returns:
        ``{section: {key: value}}`` with every section and key of ``schema``.

    Raises:
        ConfigError: one line naming the file, line, key, value and what is allowed.
    """
    name = str(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{name}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{name}: is a folder, not a scenario file") from None
    except OSError as exc:
        raise ConfigError(f"{name}: cannot read ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{name}: not UTF-8 text (byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = " ".join(str(exc).split())
        raise ConfigError(f"{name}: invalid TOML: {message}") from None
    values = default_scenario(schema)
    for section, entries in _check_tree(data, schema, _Where(name, _key_lines(text))).items():
        values[section].update(entries)
    return values


def merge(
    defaults_from_file: Mapping[str, Mapping[str, Any]],
    overrides: Mapping[str, Mapping[str, Any] | None],
    *,
    schema: Schema | None = None,
    source: str = "command line",
) -> dict[str, dict[str, Any]]:
    """Settings from a file with command-line flags on top; the inputs are not modified.

    Args:
        defaults_from_file: ``{section: {key: value}}``, e.g. from :func:`load_scenario`.
        overrides: ``{section: {key: value}}`` of flag values; ``None`` means "flag not given"
            and keeps the file's value.
        schema: when given, every override is checked (and converted) like a file value.
        source: names the origin of overrides in error messages.

    Raises:
        ConfigError: an override names an unknown section or key, or (with ``schema``) has a
            value its field does not accept.
    """
    merged = copy.deepcopy({s: dict(v) for s, v in defaults_from_file.items()})
    known = schema if schema is not None else merged
    where = _Where(source)
    for section, entries in overrides.items():
        if entries is None:
            continue
        if section not in known:
            hint = _did_you_mean(section, list(known), "[{}]")
            raise ConfigError(f"{source}: unknown section [{section}]{hint}")
        for key, value in entries.items():
            if value is None:
                continue
            if key not in known[section]:
                hint = _did_you_mean(key, list(known[section]), "'{}'")
                raise ConfigError(f"{source}: unknown key '{key}' in [{section}]{hint}")
            if schema is not None:
                value = _check_entry(schema, section, key, value, where)
            merged.setdefault(section, {})[key] = copy.deepcopy(value)
    return merged


# --------------------------------------------------------------------------------------------
# Back to TOML
# --------------------------------------------------------------------------------------------

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else _toml_string(key)


def _toml_string(text: str) -> str:
    out = ['"']
    for ch in text:
        code = ord(ch)
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif code < 0x20 or code == 0x7F:
            out.append(f"\\u{code:04X}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_value(value: Any) -> str:
    if hasattr(value, "item") and callable(value.item) and getattr(value, "ndim", None) == 0:
        value = value.item()  # NumPy scalars
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)  # shortest round-trip form, always with '.' or 'e'
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        inner = ", ".join(f"{_toml_key(str(k))} = {_toml_value(v)}" for k, v in value.items())
        return "{ " + inner + " }" if inner else "{}"
    raise TypeError(f"cannot write {type(value).__name__} {value!r} as TOML")


def format_scenario(
    values: Mapping[str, Mapping[str, Any]],
    schema: Schema | None = None,
    *,
    header: str | None = None,
) -> str:
    """Render ``{section: {key: value}}`` as TOML that :func:`load_scenario` reads back equal.

    Args:
        values: effective settings, e.g. from :func:`merge`.
        schema: when given, each key gets its ``help`` as a comment line above it.
        header: optional comment lines put at the top.
    """
    lines: list[str] = []
    if header:
        lines.extend(f"# {line}".rstrip() for line in header.splitlines())
        lines.append("")
    for section, entries in values.items():
        lines.append(f"[{_toml_key(section)}]")
        fields = schema.get(section, {}) if schema is not None else {}
        for key, value in entries.items():
            field = fields.get(key)
            if field is not None and field.help:
                lines.append(f"# {field.help}")
            lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines)


def bundled_scenario(name: str = "paper") -> Path:
    """Path of a scenario shipped in ``qcm_jax/data`` (``"paper"`` → ``data/paper.toml``).

    Raises:
        ConfigError: no such bundled scenario (the message lists those available).
    """
    folder = Path(__file__).resolve().parent / "data"
    path = folder / f"{name}.toml"
    if not path.is_file():
        available = ", ".join(sorted(p.stem for p in folder.glob("*.toml"))) or "none"
        raise ConfigError(f"bundled scenario {name!r}: not found; available: {available}")
    return path
