"""`python -m scantalk_addon batch MANIFEST --out DIR`: the CLI's batch command (registered on cli.py's parser tree by `add_command`).

Exit status: 0 when every row is done (now or by an earlier run), 1 when any row failed (see
DIR/report.json; fix those rows and rerun the same command: done rows are skipped), 2 for a
manifest or setting the batch cannot start with, 130 when interrupted (rerun to finish).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..console.options import align as align_option
from ..console.output import say as _say


def add_command(sub: argparse._SubParsersAction) -> None:
    """Register `batch` on the CLI's subparsers."""
    ba = sub.add_parser("batch", help="animate every row of a manifest on Dask; resumable",
                        description="Animate each row of MANIFEST (CSV or JSON lines: mesh, audio and optional "
                                    "style, align, output, strength, id; paths relative to the manifest) into DIR, "
                                    "on a Dask cluster. Rows already done with the same inputs are skipped; "
                                    "DIR/report.json and report.csv list every row. Exit 0: all rows done, "
                                    "1: some failed (see the report), 2: cannot start. Needs requirements-batch.txt.")
    ba.add_argument("manifest", metavar="MANIFEST", help="the .csv or .jsonl manifest")
    ba.add_argument("--out", required=True, metavar="DIR", help="output folder (outputs, report.json, report.csv)")
    ba.add_argument("--scheduler", default="local", metavar="local|ADDRESS",
                    help="'local' starts a cluster on this machine (default); tcp://HOST:8786 uses a running "
                         "`dask scheduler`")
    ba.add_argument("--workers", type=int, default=None, metavar="N", help="local worker processes (default: cores)")
    ba.add_argument("--threads-per-worker", type=int, default=None, metavar="N", help="local: default 1")
    ba.add_argument("--retries", type=int, default=0, metavar="N",
                    help="retry a row this many times after an unexpected error (default 0)")
    ba.add_argument("--checkpoint", metavar="CKPT", default=None, help="as for animate")
    ba.add_argument("--align", type=align_option, default="none", metavar="{none,blender,auto,T.json}",
                    help="alignment of rows with an empty align cell (default: none)")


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
