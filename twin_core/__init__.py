"""Boiler Twin's pure numerical core.

Models, governors, scenarios, simulation and causal structure. Nothing here touches
the network, a clock, a file system outside packaged data, or the environment: time
is an argument, and every function works on arrays with a leading batch axis over
boilers.
"""
