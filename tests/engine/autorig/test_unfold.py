"""The unfold pass (autorig/unfold.py): a key's folded faces are hinged back with the least change, where the
template's own key does not turn the skin that far itself."""

from __future__ import annotations

import numpy as np
import pytest

from scantalk_addon.autorig.unfold import LIMIT_DEG, NEVER_DEG, RINGS, SWING_BACK_DEG, TemplateGate, Unfold


def _grid(n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A flat n x n grid in z = 0 (1 unit spacing), two triangles per square, normals +z."""
    x, y = np.meshgrid(np.arange(n, dtype=np.float64), np.arange(n, dtype=np.float64))
    v = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    i = np.arange(n - 1)
    a = (i[None, :] + n * i[:, None]).ravel()
    f = np.concatenate([np.column_stack([a, a + 1, a + n + 1]), np.column_stack([a, a + n + 1, a + n])])
    return v, f


def _turns(v: np.ndarray, f: np.ndarray, d: np.ndarray) -> np.ndarray:
    def normals(p):
        n = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
        return n / np.linalg.norm(n, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip((normals(v) * normals(v + d)).sum(axis=1), -1, 1)))


def _folding_key(v: np.ndarray, n: int = 12) -> tuple[np.ndarray, int]:
    """A smooth bump with one vertex pushed in-plane across its neighbours: the faces round it turn over."""
    centre = (n // 2) * n + n // 2
    d = np.zeros_like(v)
    r2 = ((v[:, :2] - v[centre, :2]) ** 2).sum(axis=1)
    d[:, 2] = 0.8 * np.exp(-r2 / 8.0)
    d[centre, 0] += 1.6  # past its right-hand neighbour
    return d, centre


def test_a_key_that_folds_no_face_is_returned_as_it_is() -> None:
    v, f = _grid()
    d = np.zeros_like(v)
    d[:, 2] = 0.3 * np.sin(v[:, 0])
    assert _turns(v, f, d).max() < LIMIT_DEG
    assert Unfold(v, f)(d) is d


def test_a_folded_vertex_is_hinged_back_under_the_limit_with_a_change_that_stays_local() -> None:
    v, f = _grid(24)
    d, centre = _folding_key(v, 24)
    assert _turns(v, f, d).max() > 150.0  # the key as made folds faces over
    out = Unfold(v, f)(d)
    assert _turns(v, f, out).max() < LIMIT_DEG
    hops = np.abs(v[:, :2] - v[centre, :2]).max(axis=1)  # grid rings round the folded vertex (a bound)
    change = np.linalg.norm(out - d, axis=1)
    assert change[hops > 2 * RINGS].max() < 0.03 * change.max()  # the least change: the fix stays round the fold
    assert np.array_equal(out[hops > RINGS * 6], d[hops > RINGS * 6])
    assert 0.0 < out[centre, 0] < d[centre, 0]  # the pushed vertex is pulled back part of the way


def test_a_folded_sliver_swings_back_about_its_long_edge_to_the_limit_less_the_swing_not_flat() -> None:
    v = np.array([[0.0, 0, 0], [4.0, 0, 0], [2.0, 0.2, 0.0]])  # a sliver, its apex 0.2 above the long edge
    f = np.array([[0, 1, 2]])
    d = np.array([[0.0, 0, 0], [0.3, 0, 0.2], [0.0, -0.25, 0.1]])  # the apex crosses the edge: the face flips
    assert _turns(v, f, d)[0] > 110.0
    out = Unfold(v, f)(d)
    assert _turns(v, f, out)[0] == pytest.approx(LIMIT_DEG - SWING_BACK_DEG, abs=1e-3)
    p, q = v + d, v + out
    assert np.allclose(q[1] - q[0], p[1] - p[0], atol=1e-4)  # the long edge as the key made it
    height = lambda x: np.linalg.norm(np.cross(x[2] - x[0], x[1] - x[0])) / np.linalg.norm(x[1] - x[0])  # noqa: E731
    assert height(q) == pytest.approx(height(p), rel=1e-3)  # the apex swung at its height


def test_a_face_whose_limit_is_never_is_left_folded_and_only_faces_past_the_limit_are_asked_about() -> None:
    v, f = _grid()
    d, _ = _folding_key(v)
    asked: list[np.ndarray] = []

    def never(faces: np.ndarray) -> np.ndarray:
        asked.append(faces)
        return np.full(len(faces), NEVER_DEG)

    out = Unfold(v, f)(d, never)
    assert out is d
    folded = np.flatnonzero(_turns(v, f, d) > LIMIT_DEG)
    assert len(asked) == 1 and np.array_equal(np.sort(asked[0]), folded)


def test_the_gate_leaves_faces_the_templates_own_key_turns_far_under_most_corners_and_hinges_inner_shells() -> None:
    tv, tf = _grid(4)  # the template: 18 triangles
    key = np.zeros_like(tv)
    far = tf[0]
    key[far[2], 2] = 5.0  # the template's own key turns its triangle 0 steeply (and its neighbours)
    turned = _turns(tv, tf, key) > 60.0
    assert turned[0] and not turned.all()
    calm_triangle = int(np.flatnonzero(~turned)[0])
    # mesh faces: over the turned triangle; over a calm one; one corner over the calm one; two; one uncarried
    source = np.array([0, 0, 0, calm_triangle, calm_triangle, calm_triangle, -1])
    faces = np.array([[0, 1, 2], [3, 4, 5], [0, 1, 3], [0, 3, 4], [0, 1, 6]])
    limits = TemplateGate(faces, source, tv, tf).limits(key, np.arange(len(faces)))
    assert limits.tolist() == [NEVER_DEG, LIMIT_DEG, NEVER_DEG, LIMIT_DEG, LIMIT_DEG]


def test_a_vertex_that_may_not_move_is_never_moved() -> None:
    v, f = _grid()
    d, centre = _folding_key(v)
    movable = np.ones(len(v), dtype=bool)
    movable[centre + 1] = False  # the neighbour the pushed vertex crossed (outside a region, say)
    out = Unfold(v, f, movable=movable)(d)
    assert np.array_equal(out[centre + 1], d[centre + 1])
    assert _turns(v, f, out).max() < LIMIT_DEG  # the hinge swings a corner that may move


def test_the_pass_counts_what_it_hinged_and_what_it_left_as_the_template_turns_it() -> None:
    v, f = _grid()
    d, _ = _folding_key(v)
    u = Unfold(v, f)
    u(d)
    u(d, lambda faces: np.full(len(faces), NEVER_DEG))
    folded = int((_turns(v, f, d) > LIMIT_DEG).sum())
    assert u.stats == {"hinged": folded, "left_as_the_template_turns_them": folded, "left_folded": 0,
                       "keys_left_as_made": 0}


def test_a_key_whose_hinges_would_move_a_vertex_far_is_kept_as_made(monkeypatch) -> None:
    import scantalk_addon.autorig.unfold as unfold

    v, f = _grid()
    d, _ = _folding_key(v)
    monkeypatch.setattr(unfold, "MAX_CHANGE", 0.01)  # the fix above moves a vertex by ~0.3x the key's largest
    u = Unfold(v, f)
    assert u(d) is d
    assert u.stats["keys_left_as_made"] == 1 and u.stats["hinged"] == 0
