"""`python train_runner.py '{"data": ..., "out": ...}'`: loop.train(Options(**json)) in a fresh process,
for the tests that launch training with torchrun or stop it with a signal."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from scantalk_addon.train.loop import Options, train  # noqa: E402

if __name__ == "__main__":
    train(Options(**json.loads(sys.argv[1])))
