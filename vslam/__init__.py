"""vslam: stereo ORB SLAM with a GTSAM back end, sequences, trajectories, metrics and a renderer."""

__version__ = "0.1.0"
