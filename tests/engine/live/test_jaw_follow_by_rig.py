"""Jaw follow through a rig: solved onto the character's keys, its teeth and tongue move by the rig's own jawOpen.

The network runs on the skin only (inner shells get none of its motion), so its result leaves the teeth
where they are; solving the skin onto the rig gives weights whose keys carry the teeth with the jaw (ICT's
jawOpen turns them 4 cm), never the network's per-vertex guess.
"""

from __future__ import annotations

import numpy as np

from scantalk_addon.live.jaw_follow import rig_positions
from scantalk_addon.solve.solver import Rig, solve


def test_teeth_and_tongue_follow_the_solved_jaw_open_by_the_rigs_own_offsets(ict_placed):
    v, d, names, parts = ict_placed["neutral"], ict_placed["deltas"], ict_placed["names"], ict_placed["parts"]
    skin = ict_placed["shells"].network_weights
    teeth = np.concatenate([np.arange(*parts["teeth"]), np.arange(*parts["gums_and_tongue"])])
    t = np.linspace(0, 1, 40)
    truth = np.zeros((40, len(names)))
    truth[:, names.index("jawOpen")] = np.sin(np.pi * t)
    truth[:, names.index("mouthSmile_L")] = truth[:, names.index("mouthSmile_R")] = 0.3 * t
    network = v[None] + np.einsum("tk,kvi->tvi", truth, d) * (skin > 0)[None, :, None]  # inner shells: still
    assert np.array_equal(network[:, teeth], np.repeat(v[None, teeth], 40, axis=0))
    result = solve(Rig.from_arrays(v, d, names), network, 30.0, region=skin)
    placed = rig_positions(v, d, result.weights, teeth)
    true_teeth = rig_positions(v, d, truth, teeth)
    motion = np.linalg.norm(true_teeth - v[teeth], axis=2)
    assert motion.max() > 3.5  # cm: the rig's jawOpen carries them about 4 cm
    err = np.linalg.norm(placed - true_teeth, axis=2)
    assert err.mean() <= 0.05 * motion.mean() and err.max() <= 0.1 * motion.max()
    # not the network's guess, which left them at rest while the jaw dropped
    assert np.linalg.norm(placed - network[:, teeth], axis=2).max() > 3.5
