"""`train` and `evaluate` refuse bad input before they make or replace anything (issue 24 part 4): an --out
under a file, data with NaN, a frame rate that does not divide, a NaN prediction over an earlier metrics
file. And VOCA's templates.pkl as Python 3 writes it with protocol 2 loads, while a pickle that would run
code never runs."""

from __future__ import annotations

import codecs
import json
import os
import pickle
import shutil

import numpy as np
import pytest

from scantalk_addon.cli import main
from scantalk_addon.errors import DataError
from scantalk_addon.train.data import read_templates_pkl
from train_tiny import tiny_mesh


def _one_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


# ------------------------------------------------------------------------------------ train


def test_train_out_under_an_existing_file_is_one_error_and_makes_nothing(tiny_dir, tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    rc = main(["train", "--data", str(tiny_dir / "data"), "--out", str(tmp_path / "afile" / "run"),
               "--init", str(tiny_dir / "student.pth.tar"), "--steps", "1", "--no-progress"])
    line = _one_error(capsys)
    assert rc == 2 and "--out" in line and "afile" in line and "not a folder" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_train_out_that_is_a_file_is_one_error(tiny_dir, tmp_path, capsys):
    (tmp_path / "run").write_text("x")
    rc = main(["train", "--data", str(tiny_dir / "data"), "--out", str(tmp_path / "run"),
               "--init", str(tiny_dir / "student.pth.tar"), "--steps", "1", "--no-progress"])
    assert rc == 2 and "is a file, not a folder" in _one_error(capsys)
    assert (tmp_path / "run").read_text() == "x"


def test_a_train_refused_for_its_data_leaves_no_run_folder(tiny_dir, tmp_path, capsys):
    data = shutil.copytree(tiny_dir / "data", tmp_path / "data")
    motion = np.load(data / "clip_1.npy")
    motion[3, 5, 1] = np.nan
    np.save(data / "clip_1.npy", motion)
    rc = main(["train", "--data", str(data), "--out", str(tmp_path / "deep" / "run"),
               "--init", str(tiny_dir / "student.pth.tar"), "--steps", "1", "--no-progress"])
    line = _one_error(capsys)
    assert rc == 2 and "clip_1.npy" in line and "frame 3" in line
    assert not (tmp_path / "deep").exists()


def test_a_train_refused_for_its_init_checkpoint_leaves_no_run_folder(tiny_dir, tmp_path, capsys):
    rc = main(["train", "--data", str(tiny_dir / "data"), "--out", str(tmp_path / "run"),
               "--init", str(tmp_path / "missing.pth.tar"), "--steps", "1", "--no-progress"])
    assert rc == 2 and "missing.pth.tar" in _one_error(capsys)
    assert not (tmp_path / "run").exists()


# --------------------------------------------------------------------------------- evaluate


@pytest.fixture()
def scored(tmp_path):
    """pred.npy, gt.npy (10 frames of the tiny mesh), template.npy, lips.npy, upper.npy and an earlier metrics.json."""
    v, _ = tiny_mesh()
    rng = np.random.default_rng(0)
    motion = (v[None] + rng.normal(0, 1e-3, (10, len(v), 3))).astype(np.float32)
    np.save(tmp_path / "pred.npy", motion)
    np.save(tmp_path / "gt.npy", motion + 1e-4)
    np.save(tmp_path / "template.npy", v)
    np.save(tmp_path / "lips.npy", np.arange(0, 40))
    np.save(tmp_path / "upper.npy", np.arange(80, 160))
    (tmp_path / "metrics.json").write_text('{"MVE": 0.001, "earlier": true}')
    return tmp_path


def _evaluate(d, *extra: str) -> int:
    return main(["evaluate", "--pred", str(d / "pred.npy"), "--gt", str(d / "gt.npy"), "--template",
                 str(d / "template.npy"), "--lips", str(d / "lips.npy"), "--upper", str(d / "upper.npy"),
                 "--out", str(d / "metrics.json"), *extra])


def test_the_evaluate_cases_below_start_from_files_that_score(scored, capsys):
    assert _evaluate(scored) == 0
    assert json.loads((scored / "metrics.json").read_text())["MVE"] == pytest.approx(np.sqrt(3) * 1e-4, rel=1e-3)


@pytest.mark.parametrize("which, value", [("pred", np.nan), ("pred", np.inf), ("gt", -np.inf), ("gt", np.nan)])
def test_evaluate_refuses_nan_or_inf_naming_the_file_and_frame_and_keeps_the_earlier_metrics(scored, capsys,
                                                                                              which, value):
    arr = np.load(scored / f"{which}.npy")
    arr[7, 2, 0] = value
    np.save(scored / f"{which}.npy", arr)
    assert _evaluate(scored) == 2
    line = _one_error(capsys)
    assert f"{which}.npy" in line and "frame 7" in line
    assert (scored / "metrics.json").read_text() == '{"MVE": 0.001, "earlier": true}'


def test_evaluate_refuses_a_nan_template(scored, capsys):
    v = np.load(scored / "template.npy")
    v[11, 1] = np.nan
    np.save(scored / "template.npy", v)
    assert _evaluate(scored) == 2
    line = _one_error(capsys)
    assert "template.npy" in line and "vertex 11" in line
    assert (scored / "metrics.json").read_text() == '{"MVE": 0.001, "earlier": true}'


@pytest.mark.parametrize("gt_fps, pred_fps", [("45", "30"), ("30", "60"), ("25", "30")])
def test_evaluate_with_rates_that_do_not_divide_is_one_error_naming_both(scored, capsys, gt_fps, pred_fps):
    assert _evaluate(scored, "--gt-fps", gt_fps, "--pred-fps", pred_fps) == 2
    line = _one_error(capsys)
    assert f"--gt-fps {gt_fps}" in line and f"--pred-fps {pred_fps}" in line


@pytest.mark.parametrize("flag", ["--gt-fps", "--pred-fps"])
def test_evaluate_with_a_zero_rate_is_one_error(scored, capsys, flag):
    assert _evaluate(scored, flag, "0") == 2
    assert flag in _one_error(capsys)


def test_evaluate_60_fps_ground_truth_against_30_fps_predictions_scores(scored, capsys):
    np.save(scored / "gt.npy", np.repeat(np.load(scored / "gt.npy"), 2, axis=0))
    assert _evaluate(scored, "--gt-fps", "60") == 0
    assert json.loads((scored / "metrics.json").read_text())["frames"] == 10


def test_evaluate_out_under_a_file_is_refused_before_anything_is_read(scored, capsys):
    (scored / "pred.npy").unlink()  # would be an error about the prediction if anything were read first
    rc = main(["evaluate", "--pred", str(scored / "pred.npy"), "--gt", str(scored / "gt.npy"), "--template",
               str(scored / "template.npy"), "--lips", str(scored / "lips.npy"), "--upper",
               str(scored / "upper.npy"), "--out", str(scored / "metrics.json" / "m.json")])
    line = _one_error(capsys)
    assert rc == 2 and "--out" in line and "not a folder" in line


# ---------------------------------------------------------------------------- templates.pkl


def _templates() -> dict[str, np.ndarray]:
    v, _ = tiny_mesh()
    return {"FaceTalk_170725_00137_TA": v.astype(np.float64), "FaceTalk_170728_03272_TA": v[::-1].astype(np.float32),
            "empty_name_ok": np.zeros((4, 3), dtype=np.float32)}


@pytest.mark.parametrize("protocol", [0, 1, 2, 3, 4, 5])
def test_templates_pkl_of_every_protocol_loads(tmp_path, protocol):
    path = tmp_path / "templates.pkl"
    with open(path, "wb") as fh:
        pickle.dump(_templates(), fh, protocol=protocol)
    got = read_templates_pkl(path)
    for k, v in _templates().items():
        assert np.array_equal(got[k], v) and got[k].dtype == v.dtype


def test_protocol_2_carries_the_array_bytes_through_codecs_encode(tmp_path):
    """The case of the issue: what `pickle.dump(templates, f, protocol=2)` writes under Python 3."""
    data = pickle.dumps(_templates(), protocol=2)
    assert b"_codecs\nencode" in data
    (tmp_path / "templates.pkl").write_bytes(data)
    assert set(read_templates_pkl(tmp_path / "templates.pkl")) == set(_templates())


class _System:
    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


class _Call:
    def __init__(self, func, *args) -> None:
        self.func, self.args = func, args

    def __reduce__(self):
        return (self.func, self.args)


@pytest.mark.parametrize("protocol", [0, 2, 4])
def test_a_templates_pkl_that_would_run_a_command_is_refused_and_never_runs(tmp_path, protocol):
    marker = tmp_path / "PWNED"
    path = tmp_path / "templates.pkl"
    with open(path, "wb") as fh:
        pickle.dump({"FaceTalk_170725_00137_TA": _System(f"touch {marker}")}, fh, protocol=protocol)
    with pytest.raises(DataError, match="posix.system|os.system|nt.system|is not allowed"):
        read_templates_pkl(path)
    assert not marker.exists()


@pytest.mark.parametrize("payload, refused", [
    (_Call(codecs.encode, "x" * 8, "rot13"), "rot13"),  # _codecs.encode with another codec
    (_Call(codecs.encode, b"\x78\x9c", "zlib_codec"), "zlib_codec"),
    (_Call(bytes, 10**6), "bytes"),  # a size, not the empty bytes protocol 2 writes
    (_Call(eval, "1+1"), "eval"),
    (_Call(getattr, "text", "upper"), "getattr"),
])
def test_the_protocol_2_stand_ins_accept_only_what_numpy_arrays_need(tmp_path, payload, refused):
    path = tmp_path / "templates.pkl"
    data = pickle.dumps({"s": payload}, protocol=2)
    if payload.func is codecs.encode:  # pickle names codecs.encode as _codecs.encode
        assert b"_codecs" in data
    path.write_bytes(data)
    with pytest.raises(DataError, match=refused):
        read_templates_pkl(path)


def test_a_templates_pkl_of_nan_or_of_strings_is_refused(tmp_path):
    path = tmp_path / "templates.pkl"
    bad = _templates()
    bad["FaceTalk_170725_00137_TA"][3, 1] = np.nan
    path.write_bytes(pickle.dumps(bad, protocol=2))
    with pytest.raises(DataError, match="NaN"):
        read_templates_pkl(path)
    path.write_bytes(pickle.dumps({"s": np.array(["a", "b", "c"])}, protocol=2))
    with pytest.raises(DataError, match="not \\(V, 3\\)"):
        read_templates_pkl(path)


def test_a_checkpoint_holding_protocol_2_numpy_arrays_loads_and_an_os_system_one_never_runs(tmp_path):
    """net/checkpoint.py's allowlist: torch's weights-only unpickler takes `_codecs.encode` itself; both stay safe."""
    import torch

    from scantalk_addon.errors import CheckpointError
    from scantalk_addon.net.checkpoint import read_checkpoint

    good = tmp_path / "good.pth.tar"
    torch.save({"epoch": 3, "losses": np.arange(4.0), "w": torch.ones(2)}, good, pickle_protocol=2)
    obj = read_checkpoint(good)
    assert np.array_equal(obj["losses"], np.arange(4.0))
    marker = tmp_path / "PWNED"
    bad = tmp_path / "bad.pth.tar"
    torch.save({"epoch": _System(f"touch {marker}")}, bad, pickle_protocol=2)
    with pytest.raises(CheckpointError, match="system"):
        read_checkpoint(bad)
    assert not marker.exists()


# ---------------------------------------------------------------------------- FLAME_lips_idx.mat


def _lips_mat(path, compress=False):
    import scipy.io

    scipy.io.savemat(path, {"lips_idx": np.arange(1, 5)[:, None]}, do_compression=compress)
    return path


@pytest.mark.parametrize("compress", [False, True])
def test_lips_mat_reads_as_scipy_writes_it(tmp_path, compress):
    from scantalk_addon.train.data import vertex_indices

    assert vertex_indices(_lips_mat(tmp_path / "lips.mat", compress), "lip", 10).tolist() == [0, 1, 2, 3]


def test_a_lips_mat_with_an_unknown_element_type_is_a_data_error_not_a_crash(tmp_path):
    """The file the fuzz test found: scipy.io.loadmat segfaulted on it (a data element of type 44)."""
    from scantalk_addon.train.data import vertex_indices

    path = _lips_mat(tmp_path / "lips.mat")
    data = bytearray(path.read_bytes())
    at = data.index(b"lips_idx") + 8  # the name is padded to 8 bytes; the real part's tag follows
    data[at:at + 4] = (44).to_bytes(4, "little")
    path.write_bytes(bytes(data))
    with pytest.raises(DataError, match="damaged .mat file"):
        vertex_indices(path, "lip", 10)


def test_a_lips_mat_of_another_variable_or_version_is_a_data_error(tmp_path):
    import scipy.io

    from scantalk_addon.train.data import vertex_indices

    scipy.io.savemat(tmp_path / "other.mat", {"mouth": np.arange(3)})
    with pytest.raises(DataError, match="no numeric lips_idx"):
        vertex_indices(tmp_path / "other.mat", "lip", 10)
    (tmp_path / "v73.mat").write_bytes(b"MATLAB 7.3 MAT-file, Platform: GLNXA64".ljust(128, b" "))
    with pytest.raises(DataError, match="-v7.3"):
        vertex_indices(tmp_path / "v73.mat", "lip", 10)
