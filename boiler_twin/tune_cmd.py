"""``boiler-twin tune``: PI gains for the governors from the model over scenarios
(services/tune.py, twin_core/model/tuning.py, docs/tune.md)."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from boiler_twin.errors import CliError


class TuneCommand(BaseModel):
    """Chooses PI gains for a boiler's governors on its model (nominal, or calibrated
    with --params) over scenarios, minimising the integrated absolute error of pressure
    and level under constraints (level within its alarm limits less a margin, valve
    travel, overshoot), with the current gains and the SIMC rule as baselines in the same
    run. Writes DIR/tuned-<scenario>.json (each scenario with the tuned gains),
    DIR/tuning.json (gains, figures, sensitivity) and DIR/before_after.png."""

    model_config = ConfigDict(extra="forbid", validate_by_name=True)

    scenario: tuple[str, ...] = Field(
        default=("paper", "voyage:1:1800"),
        description="scenarios: built-in names, files, or voyage:SEED:SECONDS; repeatable",
    )
    out: Path = Field(description="output directory (created)")
    params: Path | None = Field(
        default=None, description='coefficients: {"k": 0.9}, or a calibration\'s result'
    )
    boiler: str | None = Field(default=None, description="the boiler of a calibration's result")
    spread: float = Field(
        default=0.05, ge=0, le=0.5, description="σ of log coefficients for the sensitivity"
    )
    draws: int = Field(default=20, ge=1, le=1000, description="coefficient draws for it")
    maxiter: int = Field(default=40, ge=1, le=1000, description="generations of the search")
    seed: int = Field(default=0, ge=0, description="the search's seed")

    def cli_cmd(self) -> None:
        from services.tune import params_file, run

        if self.boiler is not None and self.params is None:
            raise CliError("--boiler picks a boiler of a calibration's --params; give --params")
        params = params_file(self.params, self.boiler)
        o = run(
            self.scenario,
            self.out,
            params=params,
            spread=self.spread,
            draws=self.draws,
            maxiter=self.maxiter,
            seed=self.seed,
        )
        r = o.result
        print(f"tuned {', '.join(r.current.inputs)} in {r.evaluations} runs")
        head = [k for k in o.table[0] if not k.endswith(")")]
        print("  " + " | ".join(head))
        for row in o.table:
            print("  " + " | ".join(_cell(row[h]) for h in head))
        for name, g in (("current", r.current), ("simc", r.simc), ("tuned", r.tuned)):
            if g is not None:
                text = ", ".join(f"{i} kp {p:.4g} ki {k:.4g}" for i, p, k in
                                 zip(g.inputs, g.kp, g.ki, strict=True))  # fmt: skip
                print(f"  {name}: {text} (score {r.costs[name]:.3f}; current 1)")
        for line in r.edges:
            print(f"  warning: {line}")
        for name, s in o.sensitivity.items():
            print(
                f"  sensitivity ({s['draws']} draws, σ {self.spread:g}): {name} IAE "
                f"{s['relative_iae_median']:.2f} (p90 {s['relative_iae_p90']:.2f}) of the current "
                f"at nominal, level margin ≥ {s['level_margin_min_mm']:.0f} mm, "
                f"{s['violated']} draws violate a constraint"
            )
        for f in o.files:
            print(f"  {f}")


def _cell(v: object) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)
