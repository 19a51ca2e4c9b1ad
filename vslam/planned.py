"""A small command shell for tools whose sub-commands are planned but not yet built."""
from __future__ import annotations

import argparse
import sys


def planned_main(prog: str, description: str, commands: dict[str, str], argv=None) -> int:
    p = argparse.ArgumentParser(prog=prog, description=description,
                                epilog="planned sub-commands: " + ", ".join(commands))
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name, text in commands.items():
        sub.add_parser(name, help=f"{text} (planned)", description=f"{text} (planned)")
    args = p.parse_args(argv)
    if args.command is None:
        print(f"{prog}: {description}\nplanned sub-commands:")
        for name, text in commands.items():
            print(f"  {name:<8} {text}")
        return 0
    print(f"{prog} {args.command}: error: not available yet in this version (planned)",
          file=sys.stderr)
    return 2
