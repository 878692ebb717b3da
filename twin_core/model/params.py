"""Named parameter sets, loaded as data and validated once when built."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class ParamSpec:
    """One model coefficient: its unit, meaning and the open interval it must lie in."""

    name: str
    unit: str
    description: str
    lower: float = 0.0
    upper: float = math.inf

    def check(self, value: float, where: str) -> None:
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise ValueError(f"{where}.{self.name}: expected a number, got {value!r}")
        if not math.isfinite(value) or not (self.lower < value < self.upper):
            raise ValueError(
                f"{where}.{self.name} = {value}: must lie in ({self.lower}, {self.upper}) "
                f"[{self.unit}]"
            )


@dataclass(frozen=True)
class ParamSet:
    """A named, validated set of coefficients for one model."""

    model: str
    name: str
    label: str
    values: Mapping[str, float] = field(default_factory=dict)

    def with_overrides(
        self, overrides: Mapping[str, float], specs: tuple[ParamSpec, ...]
    ) -> ParamSet:
        """A copy with some coefficients replaced, validated; unknown names are errors."""
        merged = dict(self.values)
        merged.update(overrides)
        return build_param_set(self.model, f"{self.name}+overrides", self.label, merged, specs)

    def arrays(self, batch: int) -> dict[str, NDArray[np.float64]]:
        """Each coefficient broadcast to the batch axis."""
        return {k: np.full(batch, v) for k, v in self.values.items()}


def build_param_set(
    model: str, name: str, label: str, values: Mapping[str, float], specs: tuple[ParamSpec, ...]
) -> ParamSet:
    """Validate a full set of coefficients against the model's specs."""
    where = "params"
    known = {s.name for s in specs}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"{where}: unknown parameter {unknown[0]!r}; known: {sorted(known)}")
    missing = sorted(known - set(values))
    if missing:
        raise ValueError(f"{where}: missing parameter {missing[0]!r}")
    for s in specs:
        s.check(values[s.name], where)
    return ParamSet(
        model, name, label, MappingProxyType({s.name: float(values[s.name]) for s in specs})
    )


def _catalogue() -> dict[str, dict[str, dict[str, object]]]:
    text = resources.files("twin_core").joinpath("data/params.json").read_text()
    data: dict[str, dict[str, dict[str, object]]] = json.loads(text)
    return data


def param_set_names(model: str) -> list[str]:
    return sorted(_catalogue().get(model, {}))


def load_param_set(model: str, name: str, specs: tuple[ParamSpec, ...]) -> ParamSet:
    """A named set from the packaged catalogue (twin_core/data/params.json)."""
    sets = _catalogue().get(model, {})
    if name not in sets:
        raise ValueError(
            f"unknown parameter set {name!r} for model {model!r}; known: {sorted(sets)}"
        )
    entry = sets[name]
    values = entry["values"]
    if not isinstance(values, dict):
        raise ValueError(f"parameter set {name!r} of {model!r}: values must be a mapping")
    return build_param_set(model, name, str(entry["label"]), values, specs)
