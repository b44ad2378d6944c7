"""csa6d info FILE.mcap"""
from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("info", help="describe an MCAP file: topics, RGB-D streams, objects, ground truth")
    p.add_argument("file", help="an MCAP file")
    p.add_argument("--check", action="store_true", help="also check every chunk against its CRC; exit 1 if any "
                                                         "is damaged")
    p.set_defaults(func=run)


def run(args) -> int:
    from recordings.info import format_info, inspect
    print(format_info(inspect(args.file)))
    if not args.check:
        return 0
    from recordings.mcap_io import check_chunks
    damaged = check_chunks(args.file)
    if not damaged:
        print("check:     every chunk matches its CRC")
        return 0
    print(f"check:     {len(damaged)} damaged chunk(s):")
    for d in damaged:
        print(f"    {d.describe()}")
    return 1
