"""Fault commands from the bus: checked, counted, handed to the simulator's loop.

A command arrives on ``{prefix}/{vessel}/{boiler}/sim/fault`` (a put, or the payload of
a get, which is answered). It must decode as a ``FaultCommand`` (services.bus.codec,
strict), name a boiler of this fleet and describe a fault the core can apply
(twin_core.plant.faults.make_fault: a known signal or actuator, a magnitude that suits the
kind). Anything else is rejected with a ``Reason`` that is counted, never raised into
zenoh's thread. Accepted faults wait in a queue for the loop, which owns the fault set.
``FaultIntake.submit`` is the whole path from a key, an encoding and bytes to an
accepted fault or a counted reject; the service's put and get handlers only call it.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence

import zenoh

from services.bus import BoilerId, DecodeError, KeySpace, Reason, RejectCounter, decode
from services.bus.keys import KeyExprError, KeyKind
from services.bus.schemas import FaultCommand
from services.bus.zenoh_config import check_encoding
from twin_core.plant.faults import Fault, FaultError, make_fault


class FaultIntake:
    """Turns fault commands into core faults for one fleet; safe from any thread."""

    def __init__(self, keys: KeySpace, boilers: Sequence[BoilerId], signals: Sequence[str]):
        self.keys = keys
        self.boilers = tuple(boilers)
        self.signals = tuple(signals)
        self._index = {b: i for i, b in enumerate(self.boilers)}
        self.rejects = RejectCounter()
        self._lock = threading.Lock()
        self._pending: list[Fault] = []
        self.accepted = 0

    def boiler_of(self, key: str) -> int:
        """The fleet index of the boiler a ``sim/fault`` key names; DecodeError if it
        names none of ours."""
        try:
            parsed = self.keys.parse(key)
        except KeyExprError as err:
            raise DecodeError(Reason.INVALID_VALUE, f"key {key!r}: {err}", "key") from None
        boiler = BoilerId(parsed.vessel, parsed.boiler)
        if parsed.kind is not KeyKind.SIM or parsed.name != "fault":
            raise DecodeError(Reason.INVALID_VALUE, f"key {key!r} is not a sim/fault key", "key")
        if boiler not in self._index:
            raise DecodeError(
                Reason.INVALID_VALUE, f"key {key!r}: no boiler {boiler} in this simulator", "key"
            )
        return self._index[boiler]

    def to_fault(self, key: str, command: FaultCommand) -> Fault:
        """The core fault a decoded command on ``key`` stands for; DecodeError if the core
        cannot apply it (reason ``invalid_value``, field as the core names it)."""
        boiler = self.boiler_of(key)
        try:
            return make_fault(
                command.fault_id,
                command.kind,
                command.target,
                boiler,
                command.start_s,
                command.end_s,
                command.magnitude,
                signals=self.signals,
                batch=len(self.boilers),
            )
        except FaultError as err:
            raise DecodeError(Reason.INVALID_VALUE, str(err), err.field) from None

    def submit(
        self, key: str, encoding: zenoh.Encoding | str | None, payload: bytes | None
    ) -> FaultCommand | DecodeError:
        """Check a command received on ``key`` and queue its fault; the accepted command,
        or the DecodeError that rejected it (counted). Never raises: a bug is counted as
        ``internal_error``."""
        try:
            if payload is None:
                raise DecodeError(Reason.MISSING_FIELD, "no command: the payload is empty")
            check_encoding(encoding)
            command = decode(payload, FaultCommand)
            self.accept(self.to_fault(key, command))
            return command
        except DecodeError as err:
            self.reject(err)
            return err
        except Exception as exc:  # a bug here must not kill zenoh's thread
            internal = DecodeError(Reason.INTERNAL, f"{type(exc).__name__}: {exc}")
            self.reject(internal)
            return internal

    def accept(self, fault: Fault) -> None:
        with self._lock:
            self._pending.append(fault)
            self.accepted += 1

    def reject(self, error: DecodeError | Reason) -> None:
        self.rejects.record(error)

    def drain(self) -> list[Fault]:
        """The faults accepted since the last call, in order of arrival."""
        with self._lock:
            out, self._pending = self._pending, []
        return out
