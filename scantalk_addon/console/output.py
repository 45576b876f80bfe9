"""What a command prints on stderr: one line per message, a line per pipeline stage, the fit summary."""

from __future__ import annotations

import sys


def say(msg: str) -> None:
    """One message on stderr, flushed (stdout stays free for `inspect-checkpoint`'s report)."""
    print(msg, file=sys.stderr, flush=True)


def one_line(msg: object) -> str:
    """A message folded onto one line: scripts read `error:` and `warning:` lines one per line."""
    return " ".join(str(msg).split())


def fit_summary(fit) -> str:
    """A head fit (`align.headfit.HeadFit`) as the one line `align` and `animate` print."""
    return f"alignment: scale {fit.transform.scale:.6g}, confidence {fit.confidence:.2f}"


class StageProgress:
    """Prints a line on stderr each time the pipeline enters a new stage (keeps logs short)."""

    def __init__(self) -> None:
        self.stage: str | None = None

    def __call__(self, stage: str, fraction: float) -> None:
        if stage != self.stage:
            self.stage = stage
            say(f"[{max(0.0, min(1.0, float(fraction))) * 100:3.0f}%] {stage}")
