"""The boiler models: terms, parameter sets, discretization, governors, scenarios,
the batch simulator and the causal structure. Imports nothing else of twin_core."""
