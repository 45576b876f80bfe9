"""Shared fixtures: where the read-only test material (../shared next to the repository) lives.

The shared material is required, not optional: a test that silently skipped because the data was
missing would protect nothing, so these fixtures FAIL with a message saying what is missing.
"""

from __future__ import annotations

import os
import wave
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DIR = Path(os.environ.get("SCANTALK_SHARED_DIR", REPO_ROOT.parent / "shared"))


def _require_dir(path: Path, what: str) -> Path:
    if not path.is_dir():
        pytest.fail(
            f"{what} not found at {path}: the tests need the shared test material next to the repository "
            "(or set SCANTALK_SHARED_DIR to its location)",
            pytrace=False,
        )
    return path


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    return _require_dir(SHARED_DIR, "shared test material")


@pytest.fixture(scope="session")
def oracle_dir(shared_dir: Path) -> Path:
    return _require_dir(shared_dir / "oracle", "oracle test vectors")


@pytest.fixture(scope="session")
def testdata_dir(shared_dir: Path) -> Path:
    return _require_dir(shared_dir / "testdata", "real-world test meshes")


@pytest.fixture(scope="session")
def assets_dir(shared_dir: Path) -> Path:
    return _require_dir(shared_dir / "assets", "sample speech")


@pytest.fixture(scope="session")
def cut_wav(tmp_path_factory: pytest.TempPathFactory):
    """cut(source, seconds=None, repeat=1, out=None) -> path of a WAV holding the first `seconds` of
    `source` (all of it when None), `repeat` times over: the short and long clips tests need, made
    from the oracle speech by one piece of code."""

    def cut(source: str | Path, seconds: float | None = None, repeat: int = 1, out: Path | None = None) -> str:
        out = out if out is not None else tmp_path_factory.mktemp("audio") / "clip.wav"
        with wave.open(str(source), "rb") as src:
            params = src.getparams()
            data = src.readframes(params.nframes if seconds is None else int(params.framerate * seconds))
        with wave.open(str(out), "wb") as dst:
            dst.setparams(params)
            dst.writeframes(data * repeat)
        return str(out)

    return cut


@pytest.fixture(scope="session")
def short_wav(oracle_dir: Path, cut_wav) -> str:
    """Half a second of the oracle speech (speech_b): enough for a few frames, cheap enough for any test."""
    return cut_wav(oracle_dir / "speech_b_16k.wav", 0.5)


# --- the ICT Face Model head (issue 20: shells, liveliness) -----------------------------------------------


@pytest.fixture(scope="session")
def ict_head(testdata_dir: Path) -> dict:
    """The ICT head as triangles: neutral (V, 3) float64, triangles (F, 3), names, deltas (K, V, 3) float64 and
    parts {name: (start, end)} (the kit's part ranges: ground truth for tests, never read by the engine)."""
    import numpy as np

    data = np.load(testdata_dir / "ict_facekit" / "ict_face_arkit.npz")
    counts, corners = data["poly_counts"].astype(np.int64), data["poly_indices"].astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    fans = [np.stack([corners[starts[counts == n]], corners[starts[counts == n] + j],
                      corners[starts[counts == n] + j + 1]], axis=1)
            for n in np.unique(counts) for j in range(1, n - 1)]
    return {"neutral": data["neutral"].astype(np.float64), "triangles": np.concatenate(fans),
            "names": [str(n) for n in data["names"]], "deltas": data["deltas"].astype(np.float64),
            "parts": {str(n): (int(a), int(b)) for n, (a, b) in zip(data["part_names"], data["part_ranges"])}}
