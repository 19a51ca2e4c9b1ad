"""Input/output at the edge: sequences, trajectories (and, later, map files)."""
from .sequence import Frame, Sequence, open_sequence
from .trajectory import Trajectory, read_trajectory, write_trajectory

__all__ = ["Frame", "Sequence", "open_sequence", "Trajectory", "read_trajectory",
           "write_trajectory"]
