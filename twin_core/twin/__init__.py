"""The twin: sample alignment, estimation, forecasts, diagnostics and alarms over a fleet.
Imports the model, never the simulated plant."""
