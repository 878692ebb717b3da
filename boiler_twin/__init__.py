"""Boiler Twin's entry points, above the shells: the ``boiler-twin`` command line and the
demo that runs sensors, twin and REST API together. Imports services/, api/ and
dashboards/; nothing below imports it."""
