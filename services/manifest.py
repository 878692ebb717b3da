"""The fleet manifest: the vessels and their boilers, each with its model, rating,
parameters and alarm set (docs/manifest.md).

One file, TOML (``.toml``, read by ``tomllib``) or JSON (any other name), validated here
strictly: an unknown field, a duplicate name, an unknown model or parameter, a name that
is not a key chunk is an error naming the file, the vessel, the boiler and the field, on
one line (``ManifestError``, a ValueError: exit status 2 from the CLI). ``shorthand``
builds the manifest that ``--boilers N --vessel V --model M`` stands for (``b1`` …
``bN``), and ``to_toml`` writes a manifest back as a file ``load`` reads.

The services serve a manifest's boilers in *groups*: the boilers of one vessel that
share everything the core's fleet object is built from (``twin_groups``: model, rating,
parameters, alarm set; ``sensor_groups`` adds the simulator's facts). The core stays one
vectorized fleet per group; the groups are the shell's concern.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from services.bus.keys import Vessel, validate_chunk
from twin_core.model.instruments import default_rating
from twin_core.model.models import get_model
from twin_core.model.rating import Rating

if TYPE_CHECKING:  # read only where a group needs its alarm set: the services start sooner
    from twin_core.twin.alarms import AlarmSet

__all__ = [
    "BoilerSpec",
    "Group",
    "Manifest",
    "ManifestError",
    "RatingSpec",
    "SimSpec",
    "VesselSpec",
    "load",
    "resolve",
    "sensor_groups",
    "shorthand",
    "to_toml",
    "twin_groups",
]

ModelName = Literal["seed", "bell_astrom"]
"""The models a boiler may run (twin_core.model.models)."""
RATING_PRESETS: tuple[str, ...] = ("seed", "bell_astrom")
"""Rating presets by name: each model's default rating (twin_core.model.instruments)."""
DEFAULT_SCENARIO: Mapping[str, str] = {"seed": "in_port", "bell_astrom": "steam_valve_step"}
"""The simulator's scenario for a boiler of each model when its ``sim.scenario`` is unset."""


class ManifestError(ValueError):
    """A manifest that cannot be used; the message names the file, vessel, boiler, field."""


def _boiler_chunk(value: str) -> str:
    return validate_chunk(value, "boiler")


BoilerName = Annotated[str, AfterValidator(_boiler_chunk)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RatingSpec(_Strict):
    """A boiler's nameplate (twin_core.model.rating.Rating); a field left out takes the
    value of the model's default rating."""

    nominal_pressure_bar_g: float | None = Field(
        default=None, gt=0, allow_inf_nan=False, description="nominal working pressure [bar(g)]"
    )
    level_span_mm: float | None = Field(
        default=None, gt=0, allow_inf_nan=False, description="level span ± [mm] from normal"
    )
    rated_steam_t_h: float | None = Field(
        default=None, gt=0, allow_inf_nan=False, description="rated steam output [t/h]"
    )


class SimSpec(_Strict):
    """What the sensor simulator (``boiler-twin sensors``) runs for this boiler; ignored
    by the twin and the API."""

    scenario: str | None = Field(
        default=None,
        description="built-in scenario name or file (its model must be the boiler's); "
        "default: in_port (seed), steam_valve_step (bell_astrom)",
    )
    spread: float | None = Field(
        default=None, ge=0, le=0.5, description="σ of log coefficients; default: --spread"
    )


class BoilerSpec(_Strict):
    """One boiler: its name on every key, and what the twin knows it by."""

    name: BoilerName = Field(description="the boiler's name, a key chunk (aux1, exhaust_gas)")
    model: ModelName = Field(default="seed", description="the model: seed or bell_astrom")
    rating: str | RatingSpec | None = Field(
        default=None,
        description="a preset (seed, bell_astrom) or the rating's fields; default: the "
        "model's preset",
    )
    params: dict[str, float] = Field(
        default_factory=dict,
        description="overrides of the model's nominal coefficients (ta1, k, a1, …)",
    )
    calibrated: bool = Field(
        default=False,
        description="the params were fitted to this boiler (boiler-twin calibrate): its "
        "diagnostics start from them (docs/calibrate.md#calibrated-diagnostics)",
    )
    pressure_offset_bar: float = Field(
        default=0.0,
        ge=-5.0,
        le=5.0,
        allow_inf_nan=False,
        description="the drum-pressure transmitter's known offset, measured = true + offset "
        "[bar] (a calibration's offsets.drum_pressure_bar): the twin takes it off every reading",
    )
    alarms: str = Field(
        default="builtin",
        min_length=1,
        description="the alarm set: 'builtin' (the model's) or a JSON file of definitions",
    )
    sim: SimSpec = Field(default_factory=SimSpec, description="the simulator's facts")

    @model_validator(mode="after")
    def _check(self) -> BoilerSpec:
        if isinstance(self.rating, str) and self.rating not in RATING_PRESETS:
            raise ValueError(
                f"rating: unknown preset {self.rating!r}; presets: {', '.join(RATING_PRESETS)}"
            )
        model = get_model(self.model)
        model.param_set().with_overrides(self.params, model.param_specs)  # names the field
        if self.calibrated and not self.params:
            raise ValueError("calibrated: no params (a calibration's boilers.NAME.params)")
        return self

    def full_rating(self) -> Rating:
        """The rating, a preset or the fields given over the model's default."""
        if isinstance(self.rating, str):
            return default_rating(self.rating)
        base = default_rating(self.model)
        given = {} if self.rating is None else self.rating.model_dump(exclude_none=True)
        return Rating(**{**base.__dict__, **given})


class VesselSpec(_Strict):
    """One vessel and its boilers, in the order the services serve them."""

    name: Vessel = Field(description="the vessel's name, a key chunk")
    boilers: list[BoilerSpec] = Field(min_length=1, description="its boilers (unique names)")

    @model_validator(mode="after")
    def _unique(self) -> VesselSpec:
        _no_duplicates((b.name for b in self.boilers), "boiler")
        return self


class Manifest(_Strict):
    """The fleet: its vessels (unique names)."""

    version: Literal[1] = Field(default=1, description="the manifest format's version")
    vessels: list[VesselSpec] = Field(min_length=1, description="the vessels")

    @model_validator(mode="after")
    def _unique(self) -> Manifest:
        _no_duplicates((v.name for v in self.vessels), "vessel")
        return self

    def vessel(self, name: str) -> VesselSpec:
        """One vessel by name; ManifestError naming the ones there are."""
        for v in self.vessels:
            if v.name == name:
                return v
        have = ", ".join(v.name for v in self.vessels)
        raise ManifestError(f"no vessel {name!r}; vessels: {have}")

    def boiler_ids(self) -> list[tuple[str, str]]:
        """(vessel, boiler) of every boiler, in order."""
        return [(v.name, b.name) for v in self.vessels for b in v.boilers]

    def boiler(self, vessel: str, boiler: str) -> BoilerSpec | None:
        for v in self.vessels:
            if v.name == vessel:
                return next((b for b in v.boilers if b.name == boiler), None)
        return None


def _no_duplicates(names: Iterable[str], what: str) -> None:
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise ValueError(f"duplicate {what} name {name!r}")
        seen.add(name)


# -- reading and writing ----------------------------------------------------------------


def _where(doc: Any, loc: tuple[int | str, ...]) -> str:
    """``vessel aurora, boiler aux1, rating.level_span_mm`` from a validation location."""
    parts: list[str] = []
    rest = list(loc)
    node = doc
    for kind in ("vessels", "boilers"):
        if len(rest) >= 2 and rest[0] == kind and isinstance(rest[1], int):
            items = node.get(kind) if isinstance(node, dict) else None
            item = items[rest[1]] if isinstance(items, list) and rest[1] < len(items) else None
            name = item.get("name") if isinstance(item, dict) else None
            label = kind[:-1]
            parts.append(f"{label} {name}" if isinstance(name, str) else f"{label} #{rest[1] + 1}")
            node, rest = item, rest[2:]
        else:
            break
    field = ".".join(str(p) for p in rest if not str(p).startswith(("function-", "str", "Rating")))
    if field:
        parts.append(field)
    return ", ".join(parts)


def validate(doc: object, source: str = "manifest") -> Manifest:
    """A manifest from a parsed document; ManifestError naming ``source`` and the field."""
    try:
        return Manifest.model_validate(doc)
    except ValidationError as err:
        # the deepest error: of a union (a rating preset or its fields), the member meant
        first = max(err.errors(), key=lambda e: len(e["loc"]))
        where = _where(doc, tuple(first["loc"]))
        msg = " ".join(first["msg"].removeprefix("Value error, ").split())
        raise ManifestError(f"{source}: {where + ': ' if where else ''}{msg}") from None


def load(path: str | Path) -> Manifest:
    """Read and validate the manifest at ``path`` (TOML if it ends in .toml, else JSON);
    alarm files are read relative to the manifest's folder and checked here."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ManifestError(f"manifest {path}: {err.strerror or err}") from None
    source = f"manifest {path}"
    try:
        doc = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as err:
        raise ManifestError(f"{source}: not valid {path.suffix[1:] or 'JSON'}: {err}") from None
    manifest = validate(doc, source)
    for v in manifest.vessels:
        for b in v.boilers:
            alarm_set(b, path.parent, f"{source}: vessel {v.name}, boiler {b.name}, alarms")
    return manifest


def alarm_set(boiler: BoilerSpec, base: Path, where: str = "alarms") -> AlarmSet:
    """The boiler's alarm set: the model's builtin one, or its file (relative to ``base``)."""
    from twin_core.twin.alarms import builtin_alarm_set, parse_alarm_set

    if boiler.alarms == "builtin":
        return builtin_alarm_set(boiler.model)
    path = Path(boiler.alarms)
    path = path if path.is_absolute() else base / path
    try:
        aset = parse_alarm_set(json.loads(path.read_text(encoding="utf-8")), str(path))
    except OSError as err:
        raise ManifestError(f"{where}: {path}: {err.strerror or err}") from None
    except ValueError as err:
        raise ManifestError(f"{where}: {' '.join(str(err).split())}") from None
    if aset.model != boiler.model:
        raise ManifestError(f"{where}: {path} defines alarms of {aset.model}, not {boiler.model}")
    return aset


def shorthand(boilers: int, vessel: str, model: str = "seed") -> Manifest:
    """The manifest ``--boilers N --vessel V --model M`` stands for: ``b1`` … ``bN``."""
    doc = {
        "vessels": [
            {
                "name": vessel,
                "boilers": [{"name": f"b{n}", "model": model} for n in range(1, boilers + 1)],
            }
        ]
    }
    return validate(doc, "--boilers")


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    return json.dumps(str(v))  # a TOML basic string is a JSON string


def to_toml(manifest: Manifest) -> str:
    """The manifest as a TOML file that ``load`` reads back to the same manifest."""
    lines = [f"version = {manifest.version}"]
    for v in manifest.vessels:
        lines += ["", "[[vessels]]", f"name = {_toml_value(v.name)}"]
        for b in v.boilers:
            doc = b.model_dump(exclude_none=True, exclude_defaults=True)
            lines += ["", "[[vessels.boilers]]", f"name = {_toml_value(b.name)}"]
            lines.append(f"model = {_toml_value(b.model)}")
            tables = {k: x for k, x in doc.items() if isinstance(x, dict)}
            for key, x in doc.items():
                if key not in ("name", "model") and key not in tables:
                    lines.append(f"{key} = {_toml_value(x)}")
            for key, table in tables.items():
                if table:
                    lines += [f"[vessels.boilers.{key}]"]
                    lines += [f"{k} = {_toml_value(x)}" for k, x in table.items()]
    return "\n".join(lines) + "\n"


# -- groups ---------------------------------------------------------------------------


Coefficient = float | tuple[float, ...]
"""A coefficient of a group: one value for every boiler, or one per boiler in order."""


@dataclass(frozen=True)
class Group:
    """Boilers of one vessel that one core fleet serves: the same model, rating and
    alarm set (and, for the simulator, the same scenario, spread and parameters). The
    twin's groups take coefficients per boiler: ``params`` holds a tuple, one value per
    boiler, for a coefficient the boilers differ in, and ``calibrated`` a tuple where
    some of them are calibrated and some not."""

    vessel: str
    model: str
    rating: Rating
    params: tuple[tuple[str, Coefficient], ...]
    alarms: str
    boilers: tuple[str, ...]
    scenario: str | None = None
    spread: float | None = None
    alarm_set: AlarmSet | None = field(default=None, compare=False)  # None: builtin
    calibrated: bool | tuple[bool, ...] = False  # the params were fitted to these boilers
    pressure_offset_bar: float | tuple[float, ...] = 0.0  # known transmitter offsets

    @property
    def label(self) -> str:
        return f"{self.vessel}:{self.model}[{','.join(self.boilers)}]"

    def boiler_params(self, i: int) -> dict[str, float]:
        """The coefficients the group gives its ``i``-th boiler."""
        return {k: v[i] if isinstance(v, tuple) else v for k, v in self.params}

    def boiler_overrides(self, i: int) -> dict[str, float]:
        """The ``i``-th boiler's coefficients that differ from its model's nominal."""
        nominal = get_model(self.model).param_set().values
        return {k: v for k, v in self.boiler_params(i).items() if v != nominal.get(k)}

    def boiler_pressure_offset(self, i: int) -> float:
        o = self.pressure_offset_bar
        return o[i] if isinstance(o, tuple) else o

    def boiler_calibrated(self, i: int) -> bool:
        c = self.calibrated
        return c[i] if isinstance(c, tuple) else c

    def overrides_by_boiler(self) -> dict[str, dict[str, float]]:
        """Each boiler's coefficients that differ from nominal; boilers with none left out."""
        return {b: p for i, b in enumerate(self.boilers) if (p := self.boiler_overrides(i))}

    def pressure_offsets(self) -> dict[str, float]:
        """Each boiler's known pressure offset [bar], where it is not 0."""
        return {b: x for i, b in enumerate(self.boilers) if (x := self.boiler_pressure_offset(i))}

    def calibrated_boilers(self) -> list[str]:
        return [b for i, b in enumerate(self.boilers) if self.boiler_calibrated(i)]


V = TypeVar("V", float, bool)


def one_or_each(values: Sequence[V]) -> V | tuple[V, ...]:
    """One value where every boiler has it, else the boilers' values in order."""
    return values[0] if len(set(values)) == 1 else tuple(values)


def per_boiler(
    model: str, sets: Sequence[Mapping[str, float]], calibrated: Sequence[bool]
) -> tuple[tuple[tuple[str, Coefficient], ...], bool | tuple[bool, ...]]:
    """One group's ``params`` and ``calibrated`` from each boiler's overrides of its
    model's nominal coefficients and whether each is calibrated: a coefficient only
    some boilers override takes the nominal value for the others."""
    nominal = get_model(model).param_set().values
    params = tuple(
        (name, one_or_each([float(s.get(name, nominal[name])) for s in sets]))
        for name in sorted({k for s in sets for k in s})
    )
    return params, one_or_each(list(calibrated))


def _groups(vessels: Iterable[VesselSpec], base: Path, with_sim: bool) -> list[Group]:
    """The simulator's groups split by parameters too (a scenario has one set); the
    twin's take them per boiler (``per_boiler``)."""
    out: dict[tuple[Any, ...], list[BoilerSpec]] = {}
    for v in vessels:
        for b in v.boilers:
            sim = (
                (b.sim.scenario, b.sim.spread, tuple(sorted(b.params.items()))) if with_sim else ()
            )
            out.setdefault((v.name, b.model, b.full_rating(), b.alarms, sim), []).append(b)
    groups = []
    for (vessel, model, rating, alarms, sim), specs in out.items():
        params, calibrated = per_boiler(
            model, [b.params for b in specs], [b.calibrated for b in specs]
        )
        groups.append(
            Group(
                vessel=vessel,
                model=model,
                rating=rating,
                params=params,
                alarms=alarms,
                boilers=tuple(b.name for b in specs),
                scenario=sim[0] if sim else None,
                spread=sim[1] if sim else None,
                alarm_set=None if alarms == "builtin" else alarm_set(specs[0], base),
                calibrated=calibrated,
                pressure_offset_bar=one_or_each([b.pressure_offset_bar for b in specs]),
            )
        )
    return groups


def twin_groups(vessels: Iterable[VesselSpec], base: Path) -> list[Group]:
    """The core fleets the twin (and the API) run: by vessel, model, rating and alarm
    set, in the order of their first boiler; coefficients and ``calibrated`` per boiler."""
    return _groups(vessels, base, with_sim=False)


def sensor_groups(vessels: Iterable[VesselSpec], base: Path) -> list[Group]:
    """The simulated fleets: the twin's groups, split further by scenario, spread and
    parameters (each group's ``params`` one value for all its boilers)."""
    return _groups(vessels, base, with_sim=True)


def resolve(
    manifest: Path | None, vessel: str | None, *, boilers: int, default_vessel: str, model: str
) -> tuple[list[VesselSpec], Path]:
    """The vessels a service serves: the manifest's (``vessel``: that one only), or the
    shorthand's; and the folder its alarm files are relative to."""
    if manifest is None:
        return shorthand(boilers, vessel or default_vessel, model).vessels, Path.cwd()
    doc = load(manifest)
    try:
        chosen = doc.vessels if vessel is None else [doc.vessel(vessel)]
    except ManifestError as err:
        raise ManifestError(f"manifest {manifest}: --vessel: {err}") from None
    return chosen, manifest.parent


ALL_BOILERS = "*"
"""The key of ``coefficient_sets`` for one set that every boiler takes."""


def _json_file(path: Path, flag: str) -> Any:
    try:
        return json.loads(path.read_text())
    except OSError as err:
        raise ManifestError(f"{flag} {path}: {err.strerror or err}") from None
    except ValueError as err:
        raise ManifestError(f"{flag} {path}: not JSON: {err}") from None


def coefficient_sets(
    path: Path, flag: str = "--params", models: Collection[str] | None = None
) -> dict[str, dict[str, float]]:
    """Coefficient overrides from a file: ``{"k": 0.9}`` or ``{"params": {...}}`` (one set
    for every boiler: key ``ALL_BOILERS``), or a calibration's result (``{"boilers":
    {"b1": {"params": {...}}, ...}}``: a set per boiler, keyed by its name or
    ``vessel/boiler``; docs/calibrate.md). ManifestError naming ``flag`` and the file;
    ``models``: those of the boilers that take it (a calibration of another is refused)."""
    doc = _json_file(path, flag)

    def numbers(d: Any, where: str) -> dict[str, float]:
        d = d.get("params", d) if isinstance(d, dict) else d
        if not isinstance(d, dict) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in d.values()
        ):
            raise ManifestError(
                f'{flag} {path}{where}: expected an object of numbers, e.g. {{"k": 0.9}}'
            )
        return {str(k): float(v) for k, v in d.items()}

    if isinstance(doc, dict) and isinstance(doc.get("boilers"), dict):
        fitted = doc.get("model")
        if models is not None and isinstance(fitted, str) and fitted not in models:
            raise ManifestError(
                f"{flag} {path}: a calibration of model {fitted!r}; "
                f"the boilers here run {', '.join(sorted(set(models)))}"
            )
        return {str(b): numbers(d, f": boilers.{b}") for b, d in doc["boilers"].items()}
    return {ALL_BOILERS: numbers(doc, "")}


def pressure_offsets(path: Path, flag: str = "--params") -> dict[str, float]:
    """A calibration result's determined pressure offsets [bar] by boiler (its
    ``boilers.NAME.offsets.drum_pressure_bar``); none for a file of coefficients only."""
    doc = _json_file(path, flag)
    boilers = doc.get("boilers") if isinstance(doc, dict) else None
    out: dict[str, float] = {}
    for b, d in (boilers or {}).items() if isinstance(boilers, dict) else ():
        offsets = d.get("offsets", {}) if isinstance(d, dict) else {}
        x = offsets.get("drum_pressure_bar") if isinstance(offsets, dict) else None
        if x is None:
            continue
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise ManifestError(
                f"{flag} {path}: boilers.{b}.offsets.drum_pressure_bar: not a number: {x!r}"
            )
        out[str(b)] = float(x)
    return out


def with_calibration(manifest: Manifest, path: Path) -> tuple[Manifest, list[str]]:
    """The manifest with a calibration result's boilers (``boilers.NAME``, keyed by name
    or ``vessel/boiler``) given their fitted ``params``, ``calibrated = true`` and the
    fitted pressure offset (0 where not determined); and a line per boiler changed."""
    flag = "calibration"
    doc = _json_file(path, flag)
    if not isinstance(doc, dict) or doc.get("schema") != "boiler-twin/calibration/1":
        raise ManifestError(
            f"{flag} {path}: not a calibration result (schema boiler-twin/calibration/1)"
        )
    sets, offsets = coefficient_sets(path, flag), pressure_offsets(path, flag)
    vessel, model = doc.get("vessel"), doc.get("model")
    lines: list[str] = []
    seen: set[str] = set()
    vessels = []
    for v in manifest.vessels:
        boilers = []
        for b in v.boilers:
            key = next((k for k in (f"{v.name}/{b.name}", b.name) if k in sets), None)
            if key is None or (key == b.name and vessel not in (None, v.name)):
                boilers.append(b)
                continue
            if model is not None and model != b.model:
                raise ManifestError(
                    f"{flag} {path}: boiler {key} was calibrated on {model}, the manifest's "
                    f"{v.name}/{b.name} runs {b.model}"
                )
            seen.add(key)
            offset = offsets.get(key, 0.0)
            update = {"params": sets[key], "calibrated": True, "pressure_offset_bar": offset}
            try:
                boilers.append(BoilerSpec.model_validate({**b.model_dump(), **update}))
            except ValidationError as err:
                first = err.errors(include_url=False)[0]
                where = "".join(f"{part}: " for part in first["loc"])
                msg = str(first["msg"]).removeprefix("Value error, ")
                raise ManifestError(f"{flag} {path}: boiler {key}: {where}{msg}") from None
            shown = ", ".join(f"{k} {x:.4g}" for k, x in sorted(sets[key].items()))
            was = [
                *([f"params {', '.join(f'{k} {x:.4g}' for k, x in sorted(b.params.items()))}"]
                  if b.params and b.params != sets[key] else []),
                *([f"pressure offset {b.pressure_offset_bar:+.3f} bar"]
                  if b.pressure_offset_bar != offset else []),
            ]  # fmt: skip
            lines.append(
                f"{v.name}/{b.name}: calibrated: {shown}; pressure offset {offset:+.3f} bar"
                + (f" (replaced: {'; '.join(was)})" if was else "")
            )
        vessels.append(v.model_copy(update={"boilers": boilers}))
    unknown = sorted(set(sets) - seen)
    if unknown:
        of = f"vessel {vessel}'s " if vessel else ""
        raise ManifestError(f"{flag} {path}: {of}boiler {unknown[0]} is not in the manifest")
    return manifest.model_copy(update={"vessels": vessels}), lines


def group_config(group: Group) -> dict[str, Any]:
    """What a group adds to the twin's core config (twin_core.twin.step.TwinConfig)."""
    return {
        "rating": group.rating,
        "coeffs": group.params,
        "alarm_set": group.alarm_set,
        "calibrated": group.calibrated,
        "pressure_offset_bar": group.pressure_offset_bar,
    }
