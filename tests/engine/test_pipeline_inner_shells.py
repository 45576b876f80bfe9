"""The pipeline on a production head: inner shells are found and get none of the network's motion.

The ICT head (teeth, tongue, sockets, eyelashes, tear and occlusion strips inside and around its skin),
placed by AUTO: teeth, tongue and strips stay exactly where they are, the skin moves, the fit is the
skin's own, and the result says what was left out.
"""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def ict_run(ict_head, oracle_dir, tmp_path_factory, cut_wav):
    from scantalk_addon.pipeline import animate

    tmp = tmp_path_factory.mktemp("ict")
    audio = cut_wav(oracle_dir / "speech_a_16k.wav", 0.4, out=tmp / "short.wav")
    return animate(ict_head["neutral"], ict_head["triangles"], audio, str(oracle_dir / "scantalk_random.pth.tar"),
                   align="auto", cache_dir=tmp / "cache")


def test_inner_shells_get_no_network_motion_and_the_skin_does(ict_head, ict_run):
    v, parts, frames = ict_head["neutral"], ict_head["parts"], ict_run.frames
    for name in ("teeth", "gums_and_tongue", "eyelashes_left", "lacrimal_fluid_right", "eye_occlusion_left"):
        part = slice(*parts[name])
        assert np.array_equal(frames[:, part], np.repeat(v[None, part].astype(np.float32), len(frames), axis=0)), name
    skin = slice(*parts["face"])
    assert np.abs(frames[:, skin] - v[None, skin]).max() > 0
    assert "hidden shells" in ict_run.left_out and "thin strips" in ict_run.left_out


def test_the_auto_fit_of_the_whole_head_is_its_skins(ict_head, ict_run):
    from scantalk_addon.align.headfit import fit_head

    v, f = ict_head["neutral"], ict_head["triangles"]
    skin = np.zeros(len(v))
    skin[:ict_head["parts"]["head_and_neck"][1]] = 1.0
    alone = fit_head(v, f, skin)
    pts = v[skin > 0]
    offset = 1000 * np.linalg.norm(alone.transform.to_network(pts) - ict_run.alignment.transform.to_network(pts), axis=1)
    assert offset.mean() <= 1.0
    assert abs(ict_run.alignment.confidence - alone.confidence) <= 0.05
