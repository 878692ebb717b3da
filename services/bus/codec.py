"""JSON encoding and strict decoding of bus payloads.

``encode`` writes compact JSON (pydantic's ``model_dump_json``). ``decode`` reads it back
and rejects anything that is not exactly a valid message of the expected schema, with a
``DecodeError`` whose ``reason`` is a machine-readable ``Reason`` code and whose message
names the field at fault. For any bytes input, ``decode`` raises nothing else.

Checks, in order (the first failing one gives the reason):

0. on a zenoh sample (``zenoh_config.decode_sample``), the encoding
   (``wrong_encoding``);
1. size (``too_large``), UTF-8 (``invalid_utf8``), JSON syntax (``invalid_json``),
   repeated keys (``duplicate_field``); then NaN / ±Infinity literals or overflowing
   numbers (``non_finite``) and nesting deeper than ``MAX_DEPTH`` (``too_deep``);
2. the top level is an object (``not_an_object``) with a ``schema`` string
   (``missing_field`` / ``wrong_type``) that is a known schema (``unknown_schema``), of
   the expected kind (``schema_mismatch``), in a known version
   (``unknown_schema_version``);
3. the model, its first error in field order: ``missing_field``, ``unknown_field``,
   ``wrong_type``, ``unknown_unit``, ``out_of_range`` (a bound such as ``seq >= 0``),
   ``invalid_value`` (any other rule, e.g. a band's arrays differ in length).
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Iterable, Mapping
from enum import StrEnum
from typing import Any, Final, TypeVar

from pydantic import ValidationError

from services.bus.schemas import SCHEMAS, BusModel, split_schema

__all__ = [
    "MAX_DEPTH",
    "MAX_PAYLOAD_BYTES",
    "DecodeError",
    "Reason",
    "RejectCounter",
    "decode",
    "decode_any",
    "encode",
]

MAX_PAYLOAD_BYTES: Final = 4 * 1024 * 1024
"""Default size limit of one payload (a long forecast is a few hundred kB)."""

MAX_DEPTH: Final = 16
"""Deepest nesting of arrays and objects any schema needs, with room to spare."""

T = TypeVar("T", bound=BusModel)


class Reason(StrEnum):
    """Why a payload was rejected: stable codes for counters, logs and metrics."""

    WRONG_ENCODING = "wrong_encoding"
    """The zenoh sample's encoding is not application/json (see zenoh_config)."""
    TOO_LARGE = "too_large"
    INVALID_UTF8 = "invalid_utf8"
    INVALID_JSON = "invalid_json"
    DUPLICATE_FIELD = "duplicate_field"
    TOO_DEEP = "too_deep"
    NOT_AN_OBJECT = "not_an_object"
    UNKNOWN_SCHEMA = "unknown_schema"
    SCHEMA_MISMATCH = "schema_mismatch"
    UNKNOWN_SCHEMA_VERSION = "unknown_schema_version"
    MISSING_FIELD = "missing_field"
    UNKNOWN_FIELD = "unknown_field"
    WRONG_TYPE = "wrong_type"
    NON_FINITE = "non_finite"
    UNKNOWN_UNIT = "unknown_unit"
    OUT_OF_RANGE = "out_of_range"
    INVALID_VALUE = "invalid_value"
    INTERNAL = "internal_error"
    """A bug in this code, never a fault of the payload; counted rather than raised."""


class DecodeError(ValueError):
    """A rejected payload. ``reason`` is the code, ``field`` the path of the field at
    fault (``"samples[2].value"``), or None when the payload as a whole is at fault."""

    def __init__(self, reason: Reason, message: str, field: str | None = None) -> None:
        self.reason = reason
        self.field = field
        self.message = message
        super().__init__(f"{reason.value}: {message}")


def encode(model: BusModel) -> bytes:
    """The message as compact UTF-8 JSON, ``schema`` field included."""
    if not isinstance(model, BusModel):
        raise TypeError(f"encode takes a BusModel, not {type(model).__name__}")
    return model.model_dump_json().encode("utf-8")


def decode(
    payload: bytes | bytearray | memoryview,
    expected_type: type[T],
    *,
    max_bytes: int = MAX_PAYLOAD_BYTES,
) -> T:
    """Decode ``payload`` as a message of ``expected_type``, or raise DecodeError."""
    doc = _load(payload, max_bytes)
    schema = _schema_of(doc)
    older = next((m for m in expected_type.OLDER if schema == m.SCHEMA), None)
    if older is not None:  # an earlier version this reader still takes
        return _upgraded(_validate(doc, older), expected_type)
    _check_schema(doc, expected_type)
    return _validate(doc, expected_type)


def decode_any(
    payload: bytes | bytearray | memoryview, *, max_bytes: int = MAX_PAYLOAD_BYTES
) -> BusModel:
    """Decode a message of any known schema, chosen by its ``schema`` field."""
    doc = _load(payload, max_bytes)
    schema = _schema_of(doc)
    model = SCHEMAS.get(schema)
    if model is None:
        name = _schema_name(schema)
        if any(split_schema(known)[0] == name for known in SCHEMAS):
            raise DecodeError(
                Reason.UNKNOWN_SCHEMA_VERSION, f"unknown version of {name}: {schema!r}", "schema"
            )
        raise DecodeError(Reason.UNKNOWN_SCHEMA, f"unknown schema {schema!r}", "schema")
    newer = _NEWER.get(schema)
    return _validate(doc, model) if newer is None else _upgraded(_validate(doc, model), newer)


_NEWER: Final[dict[str, type[BusModel]]] = {
    old.SCHEMA: new for new in SCHEMAS.values() for old in new.OLDER
}
"""Each earlier version's schema id and the model it is read as."""


def _upgraded(old: BusModel, new: type[T]) -> T:
    """An earlier version's message as ``new`` (its ``upgraded()``), or DecodeError."""
    try:
        out = old.upgraded()  # type: ignore[attr-defined]
    except ValidationError as exc:
        raise _from_validation(exc) from None
    if not isinstance(out, new):
        raise DecodeError(Reason.INTERNAL, f"{type(old).__name__} upgrades to {type(out).__name__}")
    return out


# -- stage 1: bytes to a JSON document ------------------------------------------------


class _NonFinite:
    """Stands in for a NaN / ±Infinity literal or an overflowing number while parsing,
    so that the walk after parsing can name the field that holds it."""

    __slots__ = ("text",)

    def __init__(self, text: str) -> None:
        self.text = text


class _DuplicateError(Exception):
    def __init__(self, key: str) -> None:
        self.key = key


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateError(key)
        out[key] = value
    return out


def _load(payload: bytes | bytearray | memoryview, max_bytes: int) -> Any:
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise TypeError(f"payload must be bytes, not {type(payload).__name__}")
    if len(payload) > max_bytes:
        raise DecodeError(Reason.TOO_LARGE, f"{len(payload)} bytes exceeds {max_bytes}")
    try:
        text = bytes(payload).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DecodeError(Reason.INVALID_UTF8, f"not UTF-8 at byte {exc.start}") from None
    try:
        # numbers are parsed natively (1e999 overflows to inf, which the walk rejects);
        # NaN and Infinity literals become _NonFinite, which it names
        doc = json.loads(text, parse_constant=_NonFinite, object_pairs_hook=_no_duplicates)
    except _DuplicateError as exc:
        raise DecodeError(
            Reason.DUPLICATE_FIELD, f"field {exc.key!r} appears twice", exc.key
        ) from None
    except json.JSONDecodeError as exc:
        raise DecodeError(Reason.INVALID_JSON, f"{exc.msg} at char {exc.pos}") from None
    except RecursionError:
        raise DecodeError(Reason.TOO_DEEP, "nested too deeply to parse") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise DecodeError(Reason.INVALID_JSON, str(exc)) from None
    _walk(doc)
    return doc


def _non_finite(value: Any) -> str | None:
    """The text of a non-finite number (a NaN/Infinity literal, or a float that overflowed
    while parsing), else None."""
    if isinstance(value, _NonFinite):
        return value.text
    if type(value) is float and not math.isfinite(value):
        return repr(value)
    return None


def _finite_numbers(node: list[Any]) -> bool:
    """True if every element is a finite number, told by one sum in C (a string, a
    container, a non-finite number or an overflowing sum: False, and the walk looks)."""
    try:
        return math.isfinite(sum(node, 0.0))
    except (TypeError, OverflowError):
        return False


def _walk(doc: Any) -> None:
    """Reject non-finite numbers (naming the field) and nesting deeper than MAX_DEPTH."""
    text = _non_finite(doc)
    if text is not None:
        raise DecodeError(Reason.NON_FINITE, f"non-finite number {text!r}")
    stack: list[tuple[Any, tuple[int | str, ...]]] = [(doc, ())]
    while stack:
        node, loc = stack.pop()
        if isinstance(node, dict):
            items: Iterable[tuple[int | str, Any]] = node.items()
        elif isinstance(node, list):
            items = enumerate(node)
        else:
            continue
        if len(loc) >= MAX_DEPTH:
            raise DecodeError(
                Reason.TOO_DEEP, f"nested deeper than {MAX_DEPTH} levels at {_path(loc)!r}"
            )
        if type(node) is list and _finite_numbers(node):
            continue  # a series of numbers (a forecast's): nothing nested, nothing to name
        nested: list[tuple[Any, tuple[int | str, ...]]] = []
        for key, child in items:
            text = _non_finite(child)
            if text is not None:
                field = _path((*loc, key))
                raise DecodeError(
                    Reason.NON_FINITE, f"non-finite number {text!r} in {field!r}", field
                )
            if isinstance(child, dict | list):
                nested.append((child, (*loc, key)))
        stack.extend(reversed(nested))


# -- stage 2: the schema field --------------------------------------------------------


def _schema_of(doc: Any) -> str:
    if not isinstance(doc, dict):
        raise DecodeError(
            Reason.NOT_AN_OBJECT, f"top level is a JSON {_json_type(doc)}, not an object"
        )
    if "schema" not in doc:
        raise DecodeError(Reason.MISSING_FIELD, "field 'schema' is missing", "schema")
    schema = doc["schema"]
    if not isinstance(schema, str):
        raise DecodeError(
            Reason.WRONG_TYPE, f"field 'schema' is a {_json_type(schema)}, not a string", "schema"
        )
    return schema


def _schema_name(schema: str) -> str:
    try:
        return split_schema(schema)[0]
    except ValueError as exc:
        raise DecodeError(Reason.UNKNOWN_SCHEMA, str(exc), "schema") from None


def _check_schema(doc: Any, expected: type[BusModel]) -> None:
    schema = _schema_of(doc)
    if schema == expected.SCHEMA:
        return
    name = _schema_name(schema)
    if name == expected.schema_name():
        raise DecodeError(
            Reason.UNKNOWN_SCHEMA_VERSION,
            f"schema {schema!r}: this reader knows {expected.SCHEMA!r} only",
            "schema",
        )
    if any(split_schema(known)[0] == name for known in SCHEMAS):
        raise DecodeError(
            Reason.SCHEMA_MISMATCH, f"expected {expected.SCHEMA!r}, got {schema!r}", "schema"
        )
    raise DecodeError(Reason.UNKNOWN_SCHEMA, f"unknown schema {schema!r}", "schema")


# -- stage 3: the model ---------------------------------------------------------------

_TYPE_ERRORS: Final = frozenset(
    {
        "bool_type",
        "dict_type",
        "float_type",
        "int_type",
        "list_type",
        "model_type",
        "model_attributes_type",
        "string_type",
        "is_instance_of",
        "none_required",
    }
)
_RANGE_ERRORS: Final = frozenset(
    {"greater_than", "greater_than_equal", "less_than", "less_than_equal"}
)


def _validate(doc: dict[str, Any], model: type[T]) -> T:
    try:
        return model.model_validate(doc)
    except ValidationError as exc:
        raise _from_validation(exc) from None
    except RecursionError:
        raise DecodeError(Reason.TOO_DEEP, "nested too deeply to validate") from None
    except Exception as exc:  # a bug in a validator: report it, never crash a subscriber
        raise DecodeError(Reason.INTERNAL, f"{type(exc).__name__}: {exc}") from None


def _from_validation(exc: ValidationError) -> DecodeError:
    errors = exc.errors(include_url=False, include_input=True)
    first = errors[0]
    field = _path(first["loc"])
    reason = _reason(first["type"], first["loc"], first.get("input"))
    shown = "; ".join(f"{_path(e['loc']) or '<message>'}: {e['msg']}" for e in errors[:3])
    if len(errors) > 3:
        shown += f" (and {len(errors) - 3} more)"
    return DecodeError(reason, shown, field or None)


def _reason(kind: str, loc: tuple[int | str, ...], value: Any) -> Reason:
    if kind == "missing":
        return Reason.MISSING_FIELD
    if kind == "extra_forbidden":
        return Reason.UNKNOWN_FIELD
    if kind == "finite_number":
        return Reason.NON_FINITE
    if kind in _TYPE_ERRORS or kind.endswith("_type"):
        return Reason.WRONG_TYPE
    if kind == "literal_error":
        if not isinstance(value, str):
            return Reason.WRONG_TYPE
        if loc and loc[-1] == "unit":
            return Reason.UNKNOWN_UNIT
        return Reason.INVALID_VALUE
    if kind in _RANGE_ERRORS:
        return Reason.OUT_OF_RANGE
    return Reason.INVALID_VALUE


def _path(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def _json_type(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int | float):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        return "array"
    return "object"


# -- counting rejects -----------------------------------------------------------------


class RejectCounter:
    """Thread-safe counts of rejected payloads per reason (zenoh callbacks run on
    zenoh's threads). ``snapshot()`` copies the counts; ``reset()`` also clears them."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}

    def record(self, reject: DecodeError | Reason) -> None:
        reason = reject.reason if isinstance(reject, DecodeError) else reject
        with self._lock:
            self._counts[reason.value] = self._counts.get(reason.value, 0) + 1

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    def reset(self) -> dict[str, int]:
        """Return the counts so far and start again from zero."""
        with self._lock:
            counts, self._counts = self._counts, {}
        return counts

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._counts.values())

    def __getitem__(self, reason: Reason | str) -> int:
        key = reason.value if isinstance(reason, Reason) else reason
        with self._lock:
            return self._counts.get(key, 0)

    def merge(self, counts: Mapping[str, int]) -> None:
        """Add counts from elsewhere (another counter's snapshot)."""
        with self._lock:
            for key, n in counts.items():
                self._counts[key] = self._counts.get(key, 0) + n
