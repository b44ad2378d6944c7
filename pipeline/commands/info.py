"""csa6d info FILE.mcap"""
from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("info", help="describe an MCAP file: topics, RGB-D streams, objects, ground truth")
    p.add_argument("file", help="an MCAP file")
    p.set_defaults(func=run)


def run(args) -> int:
    from recordings.info import format_info, inspect
    print(format_info(inspect(args.file)))
    return 0
