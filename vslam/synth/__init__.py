"""The built-in renderer of indoor worlds (stereo RGB, metric depth, ground truth, laps)."""
from .sequence import SynthOptions, render_sequence
from .world import available_worlds, load_world

__all__ = ["SynthOptions", "render_sequence", "available_worlds", "load_world"]
