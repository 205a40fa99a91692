"""``piezo-force repair``: make a truncated or damaged bag readable by every tool again."""
from __future__ import annotations

import argparse
import dataclasses

from ..bag.repair import repair_bag
from ..files import check_outputs, write_json

HELP = ('repair a truncated/damaged bag (keeps every intact chunk, rebuilds indexes and '
        'metadata.yaml)')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bag', metavar='BAG', help='bag directory or bare .mcap')
    parser.add_argument('--dry-run', action='store_true', help='only report what it would do')
    parser.add_argument('--json', metavar='FILE', help='write the per-file report as JSON')


def run(args: argparse.Namespace) -> int:
    check_outputs({'BAG': args.bag}, {'--json': args.json})
    report = repair_bag(args.bag, dry_run=args.dry_run)
    print(('would repair: ' if args.dry_run and report.repaired else '') + str(report))
    if args.json:
        write_json(args.json, {'path': report.path, 'repaired': report.repaired,
                               'messages': report.messages,
                               'files': [dataclasses.asdict(f) for f in report.files]})
    return 0
