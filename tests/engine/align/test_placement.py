"""An Empty marks the network's space: object-local -> training = E^-1 O, and Show Alignment's Empty inverts it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from scantalk_addon.errors import AlignmentError
from scantalk_addon.align.placement import empty_for_fit, from_empty
from scantalk_addon.align.similarity import Similarity


def _rot(axis: str, deg: float) -> np.ndarray:
    """Right-handed rotation by `deg` degrees about one axis (x, y, z)."""
    return Rotation.from_euler(axis, deg, degrees=True).as_matrix()


def _world(scale, rot, loc) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rot * np.asarray(scale, dtype=np.float64)[None, :]
    m[:3, 3] = loc
    return m


def test_an_empty_maps_object_points_into_its_own_local_space():
    obj = _world([2.0, 2.0, 2.0], _rot("z", 30), [1.0, -2.0, 0.5])
    emp = _world([0.01, 0.01, 0.01], _rot("x", 90) @ _rot("y", 15), [0.3, 0.2, 1.7])
    sim = from_empty(emp, obj)
    pts = np.random.default_rng(0).normal(size=(20, 3))
    world = pts @ obj[:3, :3].T + obj[:3, 3]
    in_empty = (world - emp[:3, 3]) @ np.linalg.inv(emp[:3, :3]).T  # the point in the Empty's local axes
    np.testing.assert_allclose(sim.to_network(pts), in_empty, atol=1e-9)
    assert sim.scale == pytest.approx(200.0)


def test_show_alignments_empty_gives_back_the_fit():
    fit = Similarity.from_parts(0.001, _rot("x", -90) @ _rot("z", 40), [0.02, -1.5, 0.3])
    obj = _world([1.0, 1.0, 1.0], _rot("z", 10), [4.0, 0.0, 0.0])
    np.testing.assert_allclose(from_empty(empty_for_fit(fit, obj), obj).matrix, fit.matrix, atol=1e-9)


@pytest.mark.parametrize("which, fragment", [
    ("empty", "the Empty 'E' is scaled unevenly (axis scales 1, 2, 1); give it the same scale"),
    ("object", "'Head' is scaled unevenly (axis scales 1, 2, 1); apply its scale"),
    ("mirror", "mirrored or flattened"),
])
def test_uneven_or_mirrored_scales_are_refused(which, fragment):
    good, uneven = np.eye(4), _world([1.0, 2.0, 1.0], np.eye(3), [0, 0, 0])
    mirrored = _world([-1.0, 1.0, 1.0], np.eye(3), [0, 0, 0])
    emp, obj = {"empty": (uneven, good), "object": (good, uneven), "mirror": (mirrored, good)}[which]
    with pytest.raises(AlignmentError) as exc:
        from_empty(emp, obj, "E", "Head")
    assert fragment in str(exc.value)
