"""Blinks: reproducible by seed, on the set interval over a long clip, never cut short, in the pauses."""

from __future__ import annotations

import numpy as np
import pytest

from scantalk_addon.audio.pauses import pause_runs
from scantalk_addon.errors import LivelinessError
from scantalk_addon.live.blinks import BlinkSettings, blink_curve, blink_starts

FPS = 30.0


def _starts(seed: int, seconds: float = 60.0, pauses=None, **kw) -> np.ndarray:
    return blink_starts(seconds, BlinkSettings(**kw), np.random.default_rng(seed), pauses)


#: a pause of 0.8 s every 3.7 s, as phrases of speech have
PAUSES = [(t, t + 0.8) for t in np.arange(2.9, 60.0, 3.7)]


def test_the_same_seed_gives_the_same_blinks_and_another_seed_others():
    assert np.array_equal(_starts(3), _starts(3))
    assert not np.array_equal(_starts(3), _starts(4))


@pytest.mark.parametrize("interval", [2.5, 3.5, 5.0])
@pytest.mark.parametrize("pauses", [None, PAUSES], ids=["no pauses", "pauses"])
def test_the_mean_interval_over_a_minute_is_within_ten_percent_of_the_setting(interval, pauses):
    for seed in range(10):
        s = _starts(seed, pauses=pauses, interval_s=interval)
        assert abs(np.diff(s).mean() / interval - 1) <= 0.10, (seed, np.diff(s).mean())


def test_no_blink_is_shorter_than_closing_plus_opening_nor_overlaps_nor_runs_past_the_end():
    settings = BlinkSettings(interval_s=2.0, spread=0.5)
    for seed in range(10):
        s = blink_starts(20.0, settings, np.random.default_rng(seed), PAUSES)
        assert (np.diff(s) >= settings.length_s).all() and s[-1] + settings.length_s <= 20.0
        curve = blink_curve(s, int(20 * FPS), FPS, settings)
        runs = pause_runs(curve > 0)
        assert len(runs) == len(s)  # every blink is whole and apart from the next
        assert min((b - a + 1) / FPS for a, b in runs) >= settings.closing_s + settings.opening_s
        assert curve.max() == pytest.approx(1.0) and curve.min() == 0.0


def test_with_pauses_most_blinks_start_in_one():
    for seed in range(10):
        s = _starts(seed, pauses=PAUSES)
        share = np.mean([any(a <= t < b for a, b in PAUSES) for t in s])
        assert share >= 0.7, (seed, share)
    unplaced = _starts(0, pauses=PAUSES, in_pauses=False)
    assert np.array_equal(unplaced, _starts(0))  # the setting turns placement off


def test_strength_scales_the_curve():
    s = _starts(0, seconds=10.0)
    full = blink_curve(s, 300, FPS, BlinkSettings())
    np.testing.assert_allclose(blink_curve(s, 300, FPS, BlinkSettings(strength=0.5)), 0.5 * full)


@pytest.mark.parametrize("bad", [dict(interval_s=0.3), dict(interval_s=-1.0), dict(spread=1.0), dict(closing_s=0.0),
                                 dict(closed_s=-0.1), dict(strength=0.0), dict(interval_s=float("nan"))])
def test_unusable_settings_are_refused_with_a_liveliness_error(bad):
    with pytest.raises(LivelinessError):
        _starts(0, **bad)
