"""jaw._whole_pieces: a piece of the inner shells (one tooth) that the jaw vote mostly moves, or mostly keeps,
moves or stays whole; a piece it splits evenly (gums from the palate to the floor of the mouth) keeps its line."""

from __future__ import annotations

import numpy as np

from scantalk_addon.autorig.jaw import WHOLE_SHARE, _whole_pieces


def test_a_piece_the_vote_mostly_moves_moves_whole_and_an_evenly_split_one_keeps_its_line() -> None:
    tooth, split = 10, 10
    pieces = np.repeat([3, 8], [tooth, split])  # the shells the points are on (any labels)
    lower = np.zeros(tooth + split, dtype=bool)
    lower[:2] = True  # the tooth's tip voted down with the jaw: 20 % of it
    lower[tooth:tooth + 5] = True  # the gums' lower half
    assert 2 / tooth < 1 - WHOLE_SHARE
    out = _whole_pieces(lower, pieces)
    assert not out[:tooth].any()  # the tooth stays whole
    assert np.array_equal(out[tooth:], lower[tooth:])  # the gums keep the vote's line
    mostly = np.zeros_like(lower)
    mostly[1:tooth] = True  # 90 % of the tooth voted down: all of it moves
    assert _whole_pieces(mostly, pieces)[:tooth].all()
