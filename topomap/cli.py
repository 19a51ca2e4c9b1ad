"""``topomap`` command line (sub-commands planned)."""
import sys

from vslam.planned import planned_main

COMMANDS = {
    "build": "topological nodes every 1.5 m along the mapped route; a node label per frame",
    "show": "summary of a topomap: nodes, frames per node, thin nodes flagged",
}


def main(argv=None) -> int:
    return planned_main("topomap", "topological maps of mapped routes", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
