"""`python -m scantalk_addon batch MANIFEST --out DIR`: the CLI's batch command (cli.py parses it).

Exit status: 0 when every row is done (now or by an earlier run), 1 when any row failed (see
DIR/report.json; fix those rows and rerun the same command: done rows are skipped), 2 for a
manifest or setting the batch cannot start with, 130 when interrupted (rerun to finish).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def batch(args: argparse.Namespace, engine_version: str) -> int:
    from .manifest import read_manifest
    from .run import BatchError, run_batch
    from ..formats.atomic import check_writable
    from ..paths import find_checkpoint

    for flag, value, least in (("--workers", args.workers, 1), ("--threads-per-worker", args.threads_per_worker, 1),
                               ("--retries", args.retries, 0)):
        if value is not None and value < least:
            raise BatchError(f"{flag} {value} is below {least}; give {flag} {least} or more")
    rows = read_manifest(args.manifest)
    checkpoint = find_checkpoint(args.checkpoint)
    out = Path(args.out).expanduser().resolve()
    check_writable(out, "--out", folder=True)  # an --out under a file: one error line, not a traceback
    _say(f"batch: {len(rows)} row(s) from {args.manifest} into {out}; checkpoint {checkpoint}")
    try:
        summary = run_batch(rows, out, checkpoint, engine_version=engine_version, align=args.align,
                            scheduler=args.scheduler, workers=args.workers, threads=args.threads_per_worker,
                            retries=args.retries)
    except KeyboardInterrupt:
        _say(f"error: interrupted; the rows finished so far are kept (see {out / 'report.json'}); "
             "rerun the same command to finish the rest")
        return 130
    c = summary["counts"]
    _say(f"batch: {c['done']} done, {c['skipped']} already done, {c['failed']} failed of {summary['rows']} "
         f"in {summary['wall_s']:.1f} s; report {summary['report']}")
    return 0 if c["failed"] == 0 and c["pending"] == 0 else 1
