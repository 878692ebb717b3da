"""``/models``: the model catalogue, each model's variables and parameters with units
and ranges, and its causal structure (as ``boiler-twin structure --json``)."""

from __future__ import annotations

import functools
import math
from typing import Annotated

from fastapi import APIRouter, Path, Query

from api.errors import ApiError, responses
from api.schemas import (
    ModelDetail,
    ModelSummary,
    ParameterInfo,
    ParameterList,
    StructureDoc,
    VariableInfo,
)
from twin_core.model import structure
from twin_core.model.models import MODELS, Model

router = APIRouter(prefix="/models", tags=["models"])

ModelName = Annotated[
    str, Path(description="the model's name", examples=["seed", "bell_astrom"], max_length=100)
]


def _model(name: str) -> Model:
    model = MODELS.get(name)
    if model is None:
        raise ApiError(
            404, "unknown_model", f"no model {name!r}; known: {sorted(MODELS)}", field="path.name"
        )
    return model


def _bound(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _summary(m: Model) -> ModelSummary:
    return ModelSummary(
        name=m.name,
        title=m.title,
        linear=m.linear,
        states=list(m.states),
        inputs=list(m.inputs),
        outputs=list(m.outputs),
        param_sets=m.param_set_names(),
    )


def _parameters(m: Model, set_name: str) -> list[ParameterInfo]:
    values = m.param_set(set_name).values
    return [
        ParameterInfo(
            name=p.name,
            unit=p.unit,
            description=p.description,
            lower=_bound(p.lower),
            upper=_bound(p.upper),
            value=values[p.name],
        )
        for p in m.param_specs
    ]


def _variables(m: Model) -> list[VariableInfo]:
    out = []
    for name in (*m.states, *m.inputs, *m.outputs):
        lo, hi = m.ranges.get(name, (-math.inf, math.inf))
        out.append(
            VariableInfo(
                name=name,
                kind=m.group(name),
                unit=m.units.get(name, "1"),
                description=m.descriptions.get(name, ""),
                lower=_bound(lo),
                upper=_bound(hi),
            )
        )
    return out


@router.get("", summary="The model catalogue", responses=responses())
async def list_models() -> list[ModelSummary]:
    return [_summary(m) for _, m in sorted(MODELS.items())]


@router.get("/{name}", summary="One model: variables, nominal parameters", responses=responses(404))
async def get_model(name: ModelName) -> ModelDetail:
    m = _model(name)
    return ModelDetail(
        **_summary(m).model_dump(),
        variables=_variables(m),
        parameters=_parameters(m, "nominal"),
        default_initial=dict(m.default_initial),
        default_governors=dict(m.default_measured),
    )


@router.get(
    "/{name}/parameters",
    summary="A model's parameters with units, ranges and values",
    responses=responses(404),
)
async def get_model_parameters(
    name: ModelName,
    param_set: Annotated[str, Query(description="a named set", max_length=100)] = "nominal",
) -> ParameterList:
    m = _model(name)
    if param_set not in m.param_set_names():
        raise ApiError(
            404,
            "unknown_param_set",
            f"no parameter set {param_set!r} for {name}; known: {m.param_set_names()}",
            field="query.param_set",
        )
    return ParameterList(
        model=m.name,
        param_set=param_set,
        label=m.param_set(param_set).label,
        parameters=_parameters(m, param_set),
    )


@router.get(
    "/{name}/structure",
    summary="A model's causal links and feedback loops",
    description="As `boiler-twin structure --model NAME [--governors] --json` prints it.",
    responses=responses(404),
)
async def get_model_structure(
    name: ModelName,
    governors: Annotated[bool, Query(description="close the loops through the governors")] = False,
) -> StructureDoc:
    return _structure(_model(name).name, governors)


@functools.cache
def _structure(name: str, governors: bool) -> StructureDoc:
    st = structure.derive(MODELS[name], governors=governors)
    return StructureDoc.model_validate(st.to_json())
