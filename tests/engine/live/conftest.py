"""The ICT head placed in the network's space with its inner shells found (what the pipeline does first)."""

from __future__ import annotations

import pytest

from scantalk_addon.align.headfit import fit_head
from scantalk_addon.mesh.shells import find_shells


@pytest.fixture(scope="session")
def ict_placed(ict_head) -> dict:
    """ict_head plus `shells` (find_shells) and `to_network` (the AUTO fit on what the shells keep)."""
    shells = find_shells(ict_head["neutral"], ict_head["triangles"])
    fit = fit_head(ict_head["neutral"], ict_head["triangles"], shells.fit_mask.astype(float))
    return {**ict_head, "shells": shells, "to_network": fit.transform}



@pytest.fixture
def animate_cli(run_cli, tmp_path):
    """run(args) -> CompletedProcess: `python -m scantalk_addon animate ARGS` in this process (the engine conftest's
    run_cli) with the test's own operator cache."""
    return lambda args: run_cli(["animate", *args], tmp_path / "cache")
