"""train/losses.py: the official losses exactly as written in the spec, and their chunked sums."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from scantalk_addon.train.losses import Chunked, LossSpec, whole_clip


def _clip(t: int = 11, v: int = 30, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    return torch.randn((t, v, 3), generator=gen), torch.randn((t, v, 3), generator=gen), np.array([2, 5, 7, 11, 29])


def test_mse_is_torch_mse_loss_of_absolute_positions():
    pred, target, _ = _clip()
    got = whole_clip(LossSpec("mse"), pred, target)
    assert list(got) == ["rec"]
    assert float(got["rec"]) == pytest.approx(float(torch.nn.MSELoss()(target, pred)), rel=1e-7)


def test_masked_loss_as_released_differences_over_vertices():
    """Masked_Loss on (T, V, 3): x[:, 1:, :] - x[:, :-1, :] is over consecutive vertex indices."""
    pred, target, lips = _clip()
    mse = torch.nn.MSELoss()
    got = whole_clip(LossSpec("masked", vertex_velocity=True), pred, target, lips)
    assert float(got["rec"]) == pytest.approx(float(mse(pred, target)), rel=1e-6)
    assert float(got["mouth"]) == pytest.approx(float(mse(pred[:, lips, :], target[:, lips, :])), rel=1e-6)
    vel = mse(pred[:, 1:, :] - pred[:, :-1, :], target[:, 1:, :] - target[:, :-1, :])
    assert float(got["vel"]) == pytest.approx(float(vel), rel=1e-6)


def test_masked_loss_fixed_differences_over_frames():
    pred, target, lips = _clip()
    got = whole_clip(LossSpec("masked"), pred, target, lips)
    vel = torch.nn.MSELoss()(pred[1:] - pred[:-1], target[1:] - target[:-1])
    assert float(got["vel"]) == pytest.approx(float(vel), rel=1e-6)
    released = whole_clip(LossSpec("masked", vertex_velocity=True), pred, target, lips)
    assert float(got["vel"]) != pytest.approx(float(released["vel"]), rel=1e-3)


@pytest.mark.parametrize("spec", [LossSpec("mse"), LossSpec("masked"), LossSpec("masked", vertex_velocity=True)])
@pytest.mark.parametrize("step", [1, 3, 11])
def test_chunks_add_up_to_the_whole_clip(spec, step):
    pred, target, lips = _clip()
    whole = whole_clip(spec, pred, target, lips)
    crit = Chunked(spec, pred.shape[0], pred.shape[1], lips)
    sums = {k: 0.0 for k in whole}
    for start in range(0, pred.shape[0], step):
        lo = max(0, start - int(crit.needs_previous_frame))
        for k, v in crit(pred[lo:start + step], target[lo:start + step], start - lo).items():
            sums[k] += float(v)
    for k, v in whole.items():
        assert sums[k] == pytest.approx(float(v), rel=1e-6), k


def test_one_frame_clip_has_no_time_velocity():
    pred, target, lips = _clip(t=1)
    assert float(whole_clip(LossSpec("masked"), pred, target, lips)["vel"]) == 0.0


def test_masked_loss_needs_lip_indices():
    pred, target, _ = _clip()
    with pytest.raises(ValueError, match="lip"):
        whole_clip(LossSpec("masked"), pred, target, None)
