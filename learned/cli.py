"""``learned`` command line (sub-commands planned)."""
import sys

from vslam.planned import planned_main

COMMANDS = {
    "train": "train the topo-CNN and the paired conditional VAE on (rgb, depth, node) tuples",
    "eval": "check learned outputs against the geometric outputs that taught them",
    "predict": "depth and node from one RGB image",
    "sample": "sample depth maps for a node from the CVAE",
}


def main(argv=None) -> int:
    return planned_main("learned", "the GEN-SLAM learned module", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
