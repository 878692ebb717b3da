"""Blueprints: the layout a recording opens with, built from small functions."""

from __future__ import annotations

import rerun.blueprint as rrb

from dashboards.plots import PLOTS
from twin_core.models import get_model


def plot_view(
    model_name: str, root: str, title: str, columns: tuple[str, ...]
) -> rrb.TimeSeriesView:
    """A time-series view of some variables of one run."""
    m = get_model(model_name)
    contents = [f"{root}/sim/{m.group(c)}/{c}" for c in columns]
    return rrb.TimeSeriesView(origin=root, contents=contents, name=title)


def scenario_blueprint(model_name: str, root: str) -> rrb.Blueprint:
    """The study's plots as a grid of time-series views."""
    views = [plot_view(model_name, root, p.title, p.columns) for p in PLOTS[model_name]]
    return rrb.Blueprint(rrb.Grid(*views), collapse_panels=True)
