"""train/metrics.py and evaluate's file mode: LVE, MVE, FDD, ABS-FDD as compute_metrics.py computes them.

The reference below is the official script's computation transcribed from the spec (§c) in its own
style (float32 positions, per-vertex Python lists, frames pooled by concatenation), independent of
metrics.py; both frame-rate variants are checked.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from scantalk_addon.errors import DataError
from scantalk_addon.train.evaluate import evaluate_files
from scantalk_addon.train.metrics import Report, align_rate, score_sequence

V = 40
LIPS = [3, 4, 9, 17, 30]
UPPER = list(range(20, 40))


def _official(seqs, template):
    gt_all, pred_all, fdd = [], [], []
    for gt, pred in seqs:
        gt = gt.reshape(-1, V, 3)
        pred = pred.reshape(-1, V, 3)
        pred = pred[:gt.shape[0]]
        gt = gt[:pred.shape[0]]
        mp, mg = pred - template.reshape(1, V, 3), gt - template.reshape(1, V, 3)
        stds = []
        for m in (mg, mp):
            d = np.transpose(np.array([np.square(m[:, v, :]) for v in UPPER]), (1, 0, 2)).sum(axis=2)
            stds.append(np.mean(np.std(d, axis=0)))
        fdd.append(stds[0] - stds[1])
        gt_all.extend(list(gt))
        pred_all.extend(list(pred))
    gt_all, pred_all = np.array(gt_all), np.array(pred_all)
    mve = np.mean(np.linalg.norm(gt_all - pred_all, axis=2))
    lip = np.transpose(np.array([np.square(gt_all[:, v, :] - pred_all[:, v, :]) for v in LIPS]), (1, 0, 2))
    lve = np.mean(np.max(lip.sum(axis=2), axis=1))
    return {"MVE": mve, "LVE": lve, "FDD": sum(fdd) / len(fdd), "ABS_FDD": sum(abs(x) for x in fdd) / len(fdd)}


def _data(seed=0):
    rng = np.random.default_rng(seed)
    template = rng.normal(size=(V, 3)) * 0.05
    seqs = []
    for t_gt, t_pred in ((60, 30), (41, 45), (25, 25)):
        gt = (template + 0.003 * rng.normal(size=(t_gt, V, 3))).astype(np.float32)
        pred = (template + 0.003 * rng.normal(size=(t_pred, V, 3))).astype(np.float32)
        seqs.append((gt, pred))
    return template, seqs


@pytest.mark.parametrize("as_released", [False, True])
def test_metrics_equal_the_official_script(as_released):
    template, seqs = _data()
    # sequence 0 is a 60 fps ground truth: fixed, it is taken [::2]; released, it is cut as it is
    seqs = [(align_rate(gt, 60 if i == 0 else 30, 30, as_released), pred) for i, (gt, pred) in enumerate(seqs)]
    report = Report()
    for i, (gt, pred) in enumerate(seqs):
        report.add(score_sequence(f"s{i}", pred, gt, template, np.array(LIPS), np.array(UPPER)))
    got, ref = report.summary(), _official(seqs, template)
    for k in ("LVE", "MVE", "FDD", "ABS_FDD"):
        assert got[k] == pytest.approx(float(ref[k]), rel=1e-5), k
    assert got["frames"] == sum(min(len(g), len(p)) for g, p in seqs)


def test_frame_rate_fix_changes_the_metrics():
    template, seqs = _data(1)
    gt, pred = seqs[0]
    fixed = score_sequence("a", pred, align_rate(gt, 60, 30), template, np.array(LIPS), np.array(UPPER))
    released = score_sequence("a", pred, align_rate(gt, 60, 30, as_released=True), template, np.array(LIPS),
                              np.array(UPPER))
    assert fixed.frames == released.frames == 30
    assert fixed.dist_sum != released.dist_sum


def test_evaluate_files_matches_folders_by_name_and_writes_per_sequence(tmp_path):
    template, seqs = _data(2)
    for d in ("pred", "gt"):
        (tmp_path / d).mkdir()
    for i, (gt, pred) in enumerate(seqs):
        np.save(tmp_path / "gt" / f"seq{i}.npy", gt.reshape(gt.shape[0], -1))  # flat, as VOCA stores it
        np.save(tmp_path / "pred" / f"seq{i}.npy", pred)
    np.save(tmp_path / "tpl.npy", template)
    np.save(tmp_path / "lips.npy", np.array(LIPS))
    np.save(tmp_path / "upper.npy", np.array(UPPER))
    report = evaluate_files(str(tmp_path / "pred"), str(tmp_path / "gt"), str(tmp_path / "tpl.npy"),
                            str(tmp_path / "lips.npy"), str(tmp_path / "upper.npy"))
    out = report.as_json()
    assert set(out["sequences"]) == {"seq0", "seq1", "seq2"}
    ref = _official(seqs, template)
    assert out["MVE"] == pytest.approx(float(ref["MVE"]), rel=1e-5)
    json.dumps(out)  # serialisable as metrics.json
    (tmp_path / "pred" / "extra.npy").write_bytes((tmp_path / "pred" / "seq0.npy").read_bytes())
    with pytest.raises(DataError, match="extra.npy"):
        evaluate_files(str(tmp_path / "pred"), str(tmp_path / "gt"), str(tmp_path / "tpl.npy"),
                       str(tmp_path / "lips.npy"), str(tmp_path / "upper.npy"))


def test_a_prediction_with_another_vertex_count_is_refused(tmp_path):
    template, seqs = _data(3)
    np.save(tmp_path / "p.npy", np.zeros((5, V + 1, 3), np.float32))
    np.save(tmp_path / "g.npy", seqs[0][0])
    np.save(tmp_path / "tpl.npy", template)
    np.save(tmp_path / "lips.npy", np.array(LIPS))
    np.save(tmp_path / "upper.npy", np.array(UPPER))
    with pytest.raises(DataError, match="p.npy"):
        evaluate_files(str(tmp_path / "p.npy"), str(tmp_path / "g.npy"), str(tmp_path / "tpl.npy"),
                       str(tmp_path / "lips.npy"), str(tmp_path / "upper.npy"))
