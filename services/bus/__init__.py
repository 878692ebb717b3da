"""The zenoh bus of the project: key expressions, payload schemas and their codec.

``services.bus.keys``, ``.schemas`` and ``.codec`` are plain Python (no zenoh); the
names below come from them. ``services.bus.zenoh_config`` holds what needs zenoh:
session configs for the embedded and fleet deployments and put/declare helpers.
See docs/zenoh.md.
"""

from services.bus.codec import (
    DecodeError,
    Reason,
    RejectCounter,
    decode,
    decode_any,
    encode,
)
from services.bus.keys import DEFAULT_PREFIX, BoilerId, KeyExprError, KeyKind, KeySpace, ParsedKey
from services.bus.schemas import (
    SCHEMAS,
    UNITS,
    AlarmEvent,
    BusModel,
    FaultCommand,
    FaultTruth,
    Forecast,
    Reading,
    SensorBatch,
    SensorSample,
    TwinState,
)

__all__ = [
    "DEFAULT_PREFIX",
    "SCHEMAS",
    "UNITS",
    "AlarmEvent",
    "BoilerId",
    "BusModel",
    "DecodeError",
    "FaultCommand",
    "FaultTruth",
    "Forecast",
    "KeyExprError",
    "KeyKind",
    "KeySpace",
    "ParsedKey",
    "Reading",
    "Reason",
    "RejectCounter",
    "SensorBatch",
    "SensorSample",
    "TwinState",
    "decode",
    "decode_any",
    "encode",
]
