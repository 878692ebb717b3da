"""The recorder: a fleet's states, forecasts and alarm events kept where it runs (ashore,
most often), recovered across link cuts. See ``services.recorder.service``."""
