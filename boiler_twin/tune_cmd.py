"""``boiler-twin tune``: PI gains for the governors from the model over scenarios
(services/tune.py, twin_core/model/tuning.py, docs/tune.md)."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field


class TuneCommand(BaseModel):
    """Chooses PI gains for a boiler's governors on its model (nominal, or calibrated
    with --params) over scenarios, minimising the integrated absolute error of pressure
    and level under constraints (level within its alarm limits less a margin, valve
    travel, overshoot), with the current gains and the SIMC rule as baselines in the same
    run. Writes DIR/tuned-<scenario>.json (each scenario with the tuned gains),
    DIR/tuning.json (gains, figures, sensitivity) and DIR/before_after.png."""

    model_config = ConfigDict(extra="forbid", validate_by_name=True)

    scenario: list[str] = Field(
        default_factory=lambda: ["paper", "voyage:1:1800"],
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
        print(f"tuned {', '.join(o.result.current.inputs)} in {o.result.evaluations} runs")
        inputs = o.result.current.inputs
        head = ["gains", "scenario", *(f"{i}_iae" for i in inputs), "level_min_mm",
                "level_max_mm", *(f"{i}_travel" for i in inputs), "cost"]  # fmt: skip
        print("  " + "  ".join(f"{h:>14}" for h in head))
        for row in o.table:
            cells = [f"{row[h]:>14.3f}" if isinstance(row[h], float) else f"{row[h]:>14}"
                     for h in head]  # fmt: skip
            print("  " + "  ".join(cells))
        gains = {"current": o.result.current, "simc": o.result.simc, "tuned": o.result.tuned}
        for name, g in gains.items():
            if g is not None:
                text = ", ".join(f"{i} kp {p:.4g} ki {k:.4g}" for i, p, k in
                                 zip(g.inputs, g.kp, g.ki, strict=True))  # fmt: skip
                print(f"  {name}: {text}")
        for name, s in o.sensitivity.items():
            print(
                f"  sensitivity ({s['draws']} draws, σ {self.spread:g}): {name} IAE "
                f"{s['relative_iae_median']:.2f} (p90 {s['relative_iae_p90']:.2f}) of the current "
                f"at nominal, level margin ≥ {s['level_margin_min_mm']:.0f} mm, "
                f"{s['violated']} draws violate a constraint"
            )
        for f in o.files:
            print(f"  {f}")
