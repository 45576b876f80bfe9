"""Characters shared by the auto-rig metric tests: each is built once per session (remeshing is the slow part)."""

from __future__ import annotations

import pytest
from characters import CharacterSpec, build_character, load_kit


@pytest.fixture(scope="session")
def kit(testdata_dir):
    return load_kit(testdata_dir)


@pytest.fixture(scope="session")
def ict(kit):
    """The kit's own generic head, skin only, its own topology: the truth is the kit's offsets."""
    return build_character(kit, CharacterSpec("ict", identity=(0.0,) * 10, target_vertices=None))


@pytest.fixture(scope="session")
def remeshed(kit):
    """An identity, skin only, ~5k vertices, in mm, Z up, turned 20°."""
    return build_character(kit, CharacterSpec("remeshed", seed=5, target_vertices=5_000, eyes="holes", unit="mm",
                                              up="z", yaw_deg=20.0))


@pytest.fixture(scope="session")
def fused(kit):
    return build_character(kit, CharacterSpec("fused", seed=4, target_vertices=3_000, eyes="fused"))


@pytest.fixture(scope="session")
def shells(kit):
    return build_character(kit, CharacterSpec("shells", seed=4, target_vertices=3_000, eyes="shells"))
