"""The ``cerg-gym`` command line."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cerg-gym", description="Safe contact for robot arms: the CERG filter.")
    commands = parser.add_subparsers(dest="command", required=True)
    report = commands.add_parser("report", help="run the paper's experiments and write the safety report")
    report.add_argument("--quick", action="store_true", help="shorter episodes")
    report.add_argument("--out", default="reports", help="output directory (default: reports)")
    args = parser.parse_args(argv)
    if args.command == "report":
        from training.report import write_report

        write_report(args.out, quick=args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
