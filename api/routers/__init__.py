"""One router per resource: models, scenarios, boilers, alarms, health."""
