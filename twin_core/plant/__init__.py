"""The simulated boilers aboard: plant, governors in the loop, sensors, faults with their
ground truth, voyages. Imports the model, never the twin."""
