"""Checkpoint packaging: every benign way research scripts save the weights loads (and gives the
oracle's motion), every hostile pickle is refused without running anything (issue 11).

The variants are built once per session from the oracle checkpoint. Variants that differ only in
packaging are checked by state-dict equality with the oracle's weights; a Namespace + numpy
variant and the fp16 one are run through the CLI (cli.main in this process) against the oracle
output. Each hostile file would create a marker file if its pickle ran; the CLI (a real subprocess)
must exit 2 with one `error:` line naming what was refused, write nothing, and the marker must
never appear.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import pickle
import subprocess
import sys
import types
from collections import OrderedDict
from pathlib import Path, PurePosixPath

import numpy as np
import pytest
import torch

from scantalk_addon.net.checkpoint import (_benign_globals, _ndarray_reconstruct, _plain_dtype, _plain_scalar, _Refused,
                                       load_checkpoint, read_checkpoint)
from scantalk_addon.net.checkpoint_report import inspect_checkpoint
from scantalk_addon.errors import CheckpointError

REPO = Path(__file__).resolve().parents[3]
CASE = {"mesh": "flame_decimated.ply", "audio": "speech_a_16k.wav", "style": "BIWI",
        "expected": "decimated_speech_a_expected.npy"}


# ----------------------------------------------------------------------------- pickling helpers


class _Raw:
    """Pickles as the given protocol-2 opcodes: a hand-written exploit inside a real torch.save file."""

    def __init__(self, ops: bytes) -> None:
        self.ops = ops


def _pickle_module(renames: dict[str, str] | None = None) -> types.ModuleType:
    """A pickle module for `torch.save(pickle_module=)`: the pure-Python pickler, writing `_Raw`
    opcodes verbatim and renaming global modules (to write numpy 2's names under numpy 1, ...)."""
    renames = renames or {}

    class Pickler(pickle._Pickler):  # type: ignore[name-defined]
        def save(self, obj, save_persistent_id=True):
            if isinstance(obj, _Raw):
                self.write(obj.ops)
                return
            super().save(obj, save_persistent_id)

        def save_global(self, obj, name=None):
            name = name or obj.__qualname__
            module = pickle.whichmodule(obj, name)
            module = renames.get(module, module)
            self.write(pickle.GLOBAL + f"{module}\n{name}\n".encode())
            self.memoize(obj)

    mod = types.ModuleType("scantalk_test_pickle")
    mod.Pickler = Pickler  # type: ignore[attr-defined]
    mod.Unpickler = pickle.Unpickler  # type: ignore[attr-defined]
    mod.load = pickle.load  # type: ignore[attr-defined]
    return mod


def _text(s: str) -> bytes:
    b = s.encode()
    return pickle.BINUNICODE + len(b).to_bytes(4, "little") + b


def _call(global_ops: bytes, *args: bytes) -> bytes:
    """Opcodes calling the global with already-encoded arguments."""
    return global_ops + pickle.MARK + b"".join(args) + pickle.TUPLE + pickle.REDUCE


def _global(module: str, name: str) -> bytes:
    return pickle.GLOBAL + f"{module}\n{name}\n".encode()


class _OsSystem:
    """The classic: unpickling calls os.system(command)."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


LOOKALIKE_SOURCE = '''"""A module whose import runs code; it defines a class named like collections.OrderedDict."""
import os
if os.environ.get("SCANTALK_LOOKALIKE_MARKER"):
    open(os.environ["SCANTALK_LOOKALIKE_MARKER"], "w").close()


class OrderedDict(dict):
    pass
'''


# ----------------------------------------------------------------------------- the variants


@pytest.fixture(scope="session")
def oracle_ckpt(oracle_dir: Path) -> Path:
    return oracle_dir / "scantalk_random.pth.tar"


@pytest.fixture(scope="session")
def release(oracle_ckpt: Path) -> dict:
    """The oracle file as saved by the release: epoch, autoencoder_state_dict, optimizer_state_dict."""
    return torch.load(oracle_ckpt, map_location="cpu", weights_only=True)


@pytest.fixture(scope="session")
def reference_state(oracle_ckpt: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(oracle_ckpt).state


def _training_args() -> argparse.Namespace:
    """The options ScanTalk's own scantalk_train.py parses, as a script would save them as 'args'."""
    return argparse.Namespace(lr=0.0001, epochs=200, device="cuda", result_dir=Path("./results"),
                              info="", latent_channels=32, in_channels=3, lstm_layers=3, out_channels=3,
                              train_subjects="FaceTalk_170728_03272_TA F1 20171024", seed=np.int64(7))


@pytest.fixture(scope="session")
def benign(tmp_path_factory, release) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("benign")
    ae = release["autoencoder_state_dict"]
    opt = release["optimizer_state_dict"]
    history = np.linspace(0.02, 0.001, 200)
    variants = {
        "namespace_and_numpy": {**release, "epoch": np.int64(199), "args": _training_args(),
                                "best_loss": np.float64(0.00123), "loss_history": history,
                                "val_losses": [np.float32(0.002), np.float32(0.0015)],
                                "subjects": np.array(["F1", "M3"]), "trained": np.bool_(True)},
        "state_dict_key": {"epoch": 3, "state_dict": ae, "optimizer": opt, "scheduler": {"last_epoch": 3}},
        "model_key": {"model": ae, "epoch": 7, "loss": 0.5},
        "model_state_dict_key": {"model_state_dict": ae, "optimizer_state_dict": opt, "epoch": 1},
        "bare_state_dict": dict(ae),
        "bare_ordereddict_module_prefix": OrderedDict(("module." + k, v) for k, v in ae.items()),
        "module_prefix_under_state_dict": {"state_dict": {"module." + k: v for k, v in ae.items()}},
        "path_options": {**release, "args": argparse.Namespace(data=PurePosixPath("/data/vocaset"),
                                                                result_dir=Path("results"))},
        "fp16": {**release, "autoencoder_state_dict": {k: v.half() for k, v in ae.items()}},
        "bf16": {"state_dict": {k: v.bfloat16() for k, v in ae.items()}, "epoch": 3},
    }
    paths = {}
    for name, obj in variants.items():
        paths[name] = d / f"{name}.pth.tar"
        torch.save(obj, paths[name])
    paths["legacy_format"] = d / "legacy_format.pth.tar"
    torch.save(variants["namespace_and_numpy"], paths["legacy_format"], _use_new_zipfile_serialization=False)
    # The same file as another numpy would write it: numpy 2 pickles name numpy._core, numpy 1 numpy.core.
    other = {"numpy.core.multiarray": "numpy._core.multiarray", "numpy._core.multiarray": "numpy.core.multiarray"}
    paths["other_numpy_names"] = d / "other_numpy_names.pth.tar"
    torch.save(variants["namespace_and_numpy"], paths["other_numpy_names"], pickle_module=_pickle_module(other))
    return paths


@pytest.fixture(scope="session")
def hostile(tmp_path_factory, release) -> dict[str, tuple[Path, Path, str]]:
    """name → (file, marker it would create if its pickle ran, text the refusal must name)."""
    d = tmp_path_factory.mktemp("hostile")
    ae = release["autoencoder_state_dict"]
    out: dict[str, tuple[Path, Path, str]] = {}

    def save(name: str, obj: object, needle: str, marker: Path) -> None:
        path = d / f"{name}.pth.tar"
        torch.save(obj, path, pickle_module=_pickle_module())
        out[name] = (path, marker, needle)

    def touch(name: str) -> tuple[Path, str]:
        marker = d / f"PWNED_{name}"
        return marker, f"touch {marker}"

    m, cmd = touch("reduce")
    save("reduce_os_system", {"autoencoder_state_dict": ae, "epoch": _OsSystem(cmd)}, "posix.system", m)
    m, cmd = touch("object_array")
    save("code_in_numpy_object_array", {"autoencoder_state_dict": ae,
                                        "losses": np.array([0.1, _OsSystem(cmd)], dtype=object)}, "'O", m)
    m, cmd = touch("getattr")
    exploit = _call(_call(_global("builtins", "getattr"), _call(_global("builtins", "__import__"), _text("os")),
                          _text("system")), _text(cmd))
    save("getattr_import_chain", {"autoencoder_state_dict": ae, "epoch": _Raw(exploit)}, "builtins.getattr", m)
    m, cmd = touch("posix")
    save("posix_system_global", {"autoencoder_state_dict": ae, "args": _Raw(_call(_global("posix", "system"), _text(cmd)))},
         "posix.system", m)
    # A class named like collections.OrderedDict in another module: importing that module runs code.
    lookalike_dir = d / "lookalike"
    lookalike_dir.mkdir()
    (lookalike_dir / "collectionz.py").write_text(LOOKALIKE_SOURCE)
    m = d / "PWNED_lookalike"
    lookalike = _global("collectionz", "OrderedDict") + pickle.EMPTY_TUPLE + pickle.NEWOBJ
    save("ordereddict_lookalike", {"autoencoder_state_dict": _Raw(lookalike)}, "collectionz.OrderedDict", m)
    # numpy.ndarray is allowlisted (for arrays' BUILD step); calling it directly can make an object
    # array without numpy.dtype: the walk after loading must catch that.
    m = d / "PWNED_ndarray"
    obj_array = _call(_global("numpy", "ndarray"), pickle.MARK + pickle.BININT1 + b"\x02" + pickle.TUPLE, _text("O"))
    save("object_array_via_ndarray_call", {"autoencoder_state_dict": ae, "x": _Raw(obj_array)}, "'|O'", m)
    m = d / "PWNED_struct"
    save("structured_array", {"autoencoder_state_dict": ae, "x": np.zeros(2, dtype=[("a", "f4"), ("b", "O")])},
         "numpy.dtype", m)
    return out


def _cli(args: list[str], cache: Path, **env_extra: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "SCANTALK_CHECKPOINT"}
    env.update(SCANTALK_CACHE_DIR=str(cache), **env_extra)
    return subprocess.run([sys.executable, "-m", "scantalk_addon", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="session")
def op_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("opcache")


# ----------------------------------------------------------------------------- benign: loads


PACKAGING_ONLY = ["namespace_and_numpy", "state_dict_key", "model_key", "model_state_dict_key", "bare_state_dict",
                  "bare_ordereddict_module_prefix", "module_prefix_under_state_dict", "path_options",
                  "legacy_format", "other_numpy_names"]


@pytest.mark.parametrize("name", PACKAGING_ONLY)
def test_packaging_variant_loads_the_same_weights(benign, reference_state, name: str) -> None:
    weights = load_checkpoint(benign[name])
    assert weights.state.keys() == reference_state.keys()
    for k, v in reference_state.items():
        assert weights.state[k].dtype == torch.float32 and torch.equal(weights.state[k], v), k
    assert weights.warnings == ()


def test_extras_come_back_as_plain_values(benign) -> None:
    obj = read_checkpoint(benign["other_numpy_names"])  # written with the other numpy's module names
    assert isinstance(obj["args"], argparse.Namespace) and obj["args"].lr == 0.0001
    assert obj["epoch"] == 199 and isinstance(obj["epoch"], np.int64)
    np.testing.assert_array_equal(obj["loss_history"], np.linspace(0.02, 0.001, 200))
    assert obj["subjects"].tolist() == ["F1", "M3"]
    assert obj["args"].result_dir == PurePosixPath("results")  # a pure path: never touches the disk


@pytest.mark.parametrize("name, dtype", [("fp16", torch.float16), ("bf16", torch.bfloat16)])
def test_half_precision_is_cast_to_float32_with_a_warning(benign, reference_state, name, dtype) -> None:
    weights = load_checkpoint(benign[name])
    for k, v in reference_state.items():
        assert weights.state[k].dtype == torch.float32
        assert torch.equal(weights.state[k], v.to(dtype).float()), k
    (warning,) = weights.warnings
    assert str(dtype).removeprefix("torch.") in warning and "float32" in warning


def test_the_allowlist_is_gone_after_loading(benign) -> None:
    load_checkpoint(benign["namespace_and_numpy"])
    allowed = torch.serialization.get_safe_globals()
    assert not any(g in allowed for g in _benign_globals())
    with pytest.raises(pickle.UnpicklingError, match="argparse.Namespace|numpy"):
        torch.load(benign["namespace_and_numpy"], weights_only=True)


@pytest.mark.parametrize("name, tol", [("namespace_and_numpy", 1e-5), ("fp16", 1e-3)])
def test_variant_reproduces_the_oracle_through_the_cli(benign, oracle_dir, op_cache, tmp_path, name, tol,
                                                      run_cli) -> None:
    out = tmp_path / "out.npy"
    proc = run_cli(["animate", "--mesh", str(oracle_dir / CASE["mesh"]), "--audio", str(oracle_dir / CASE["audio"]),
                    "--style", CASE["style"], "--checkpoint", str(benign[name]), "--output", str(out)], op_cache)
    assert proc.returncode == 0, proc.stderr
    diff = np.abs(np.load(out).astype(np.float64) - np.load(oracle_dir / CASE["expected"]))
    assert diff.max() <= tol, f"max |Δ| {diff.max():.3g} m"
    half_warning = [ln for ln in proc.stderr.splitlines() if ln.startswith("warning:") and "float16" in ln]
    assert bool(half_warning) == (name == "fp16"), proc.stderr


# ----------------------------------------------------------------------------- hostile: refused


HOSTILE = ["reduce_os_system", "code_in_numpy_object_array", "getattr_import_chain", "posix_system_global",
           "ordereddict_lookalike", "object_array_via_ndarray_call", "structured_array"]


@pytest.mark.parametrize("name", HOSTILE)
def test_hostile_checkpoint_is_refused_in_process_and_runs_nothing(hostile, name: str, monkeypatch) -> None:
    path, marker, needle = hostile[name]
    monkeypatch.setenv("SCANTALK_LOOKALIKE_MARKER", str(marker))
    monkeypatch.syspath_prepend(str(path.parent / "lookalike"))
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path)
    assert str(exc.value).startswith(f"refused to load {path}") and needle in str(exc.value), str(exc.value)
    assert "nothing was run" in str(exc.value)
    assert not marker.exists(), "the checkpoint's pickle ran code"
    assert "collectionz" not in sys.modules


@pytest.mark.parametrize("name", ["reduce_os_system", "code_in_numpy_object_array", "getattr_import_chain",
                                  "ordereddict_lookalike"])
def test_hostile_checkpoint_exits_2_writes_nothing_runs_nothing(hostile, oracle_dir, op_cache, tmp_path, name) -> None:
    path, marker, needle = hostile[name]
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    env = {"SCANTALK_LOOKALIKE_MARKER": str(marker), "PYTHONPATH": str(path.parent / "lookalike")}
    proc = _cli(["animate", "--mesh", str(oracle_dir / CASE["mesh"]), "--audio", str(oracle_dir / CASE["audio"]),
                 "--checkpoint", str(path), "--output", str(out_dir / "a.npy")], op_cache, **env)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[-1].startswith("error: refused to load") and needle in lines[-1], proc.stderr
    assert [ln for ln in lines if ln.startswith("error:")] == lines[-1:]
    assert os.listdir(out_dir) == []
    assert not marker.exists(), "the checkpoint's pickle ran code"


def test_inspect_a_hostile_file_reports_it_and_runs_nothing(hostile, tmp_path) -> None:
    path, marker, needle = hostile["getattr_import_chain"]
    proc = _cli(["inspect-checkpoint", str(path), "--json"], tmp_path)
    assert proc.returncode == 2, proc.stderr
    report = json.loads(proc.stdout)
    assert report["usable"] is False and needle in report["problem"]
    assert len(report["sha256"]) == 64 and report["size_bytes"] == path.stat().st_size
    assert proc.stderr.strip().splitlines()[-1].startswith("error: refused to load")
    assert not marker.exists()


def test_no_weights_anywhere_lists_the_top_level_keys(tmp_path) -> None:
    path = tmp_path / "odd.pth.tar"
    torch.save({"epoch": 3, "net": {"w": 1}, "weights": [torch.zeros(2)]}, path)
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path)
    msg = str(exc.value)
    assert "no weights found" in msg and "'epoch' (int)" in msg and "'net' (dict" in msg and "'weights' (list" in msg
    for key in ("autoencoder_state_dict", "state_dict", "model_state_dict", "'model'"):
        assert key in msg


# ----------------------------------------------------------------------------- inspect-checkpoint


def test_inspect_reports_what_the_release_file_holds(oracle_ckpt, release, tmp_path, run_cli) -> None:
    import hashlib

    proc = run_cli(["inspect-checkpoint", str(oracle_ckpt), "--json"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["usable"] is True and report["problem"] == ""
    assert report["sha256"] == hashlib.sha256(oracle_ckpt.read_bytes()).hexdigest()
    assert report["weights_key"] == "autoencoder_state_dict"
    assert set(report["extras"]) == {"epoch", "optimizer_state_dict"}
    ae = release["autoencoder_state_dict"]
    assert report["tensors"] == len(ae) and report["parameters"] == sum(t.numel() for t in ae.values())
    # oracle/README.md: a small HuBERT (2 layers, hidden 768, conv width 64, FFN 256, kernel 16, 12 heads)
    assert {k: report["hubert"][k] for k in ("layers", "hidden", "conv_width", "ffn", "pos_kernel", "heads")} == \
        {"layers": 2, "hidden": 768, "conv_width": 64, "ffn": 256, "pos_kernel": 16, "heads": 12}
    assert report["network"]["latent"] == 32 and report["network"]["lstm_layers"] == 3
    assert report["network"]["encoder"]["blocks"] == report["network"]["decoder"]["blocks"] == 4


def test_inspect_text_names_extras_prefix_and_precision(benign) -> None:
    report = inspect_checkpoint(benign["namespace_and_numpy"])
    text = "\n".join(report.lines())
    assert report.usable
    assert "argparse.Namespace, 11 options" in report.extras["args"] and "lr=0.0001" in report.extras["args"]
    assert report.extras["epoch"] == "numpy int64 199"
    assert report.extras["loss_history"] == "numpy float64 array (200,)"
    for line in ("sha256", "format      torch.save zip archive", "HuBERT", "extras      8", "usable      yes"):
        assert line in text, text
    half = inspect_checkpoint(benign["module_prefix_under_state_dict"])
    assert half.weights_key == "state_dict" and half.module_prefix and "'module.' prefix removed" in "\n".join(half.lines())
    legacy = inspect_checkpoint(benign["legacy_format"])
    assert legacy.usable and legacy.format.startswith("legacy torch.save")
    fp16 = inspect_checkpoint(benign["fp16"])
    assert fp16.dtypes == {"float16": fp16.tensors} and len(fp16.warnings) == 1


def test_inspect_a_file_without_weights_exits_2_with_the_report(tmp_path, run_cli) -> None:
    path = tmp_path / "optimizer_only.pt"
    torch.save({"epoch": 3, "optimizer_state_dict": {"state": {}, "param_groups": []}}, path)
    proc = run_cli(["inspect-checkpoint", str(path)], tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "optimizer_state_dict  dict, 2 entries: state, param_groups" in proc.stdout, proc.stdout
    assert "usable      no:" in proc.stdout
    assert proc.stderr.strip().splitlines()[-1].startswith("error:") and "no weights found" in proc.stderr


def test_inspect_a_missing_file_names_it(tmp_path) -> None:
    with pytest.raises(CheckpointError, match="checkpoint not found: .*nope.pth.tar"):
        inspect_checkpoint(tmp_path / "nope.pth.tar")


def test_pickle_module_helper_writes_what_torch_reads(tmp_path) -> None:
    """The helper used above is a faithful torch.save pickler (else the hostile tests would prove nothing)."""
    path = tmp_path / "plain.pt"
    torch.save({"t": torch.arange(3.0), "n": 5}, path, pickle_module=_pickle_module())
    loaded = torch.load(path, weights_only=True)
    assert torch.equal(loaded["t"], torch.arange(3.0)) and loaded["n"] == 5
    raw = io.BytesIO()
    _pickle_module().Pickler(raw, protocol=2).dump(_Raw(_call(_global("builtins", "len"), _text("abc"))))
    assert pickle.loads(raw.getvalue()) == 3  # the exploit opcodes really call the global


@pytest.mark.parametrize("call", [
    lambda: _ndarray_reconstruct(np.matrix, (0,), b"b"),  # a subclass: its own __setstate__
    lambda: _ndarray_reconstruct(np.ndarray, (0,), b"O"),  # empty object array, filled by BUILD
    lambda: _ndarray_reconstruct(np.ndarray, (0,), 42),
    lambda: _plain_dtype("O8", False, True),
    lambda: _plain_dtype([("a", "f4")], False, True),  # structured: only names are accepted
    lambda: _plain_dtype(np.float64, False, True),  # a type object: only names are accepted
    lambda: _plain_scalar(np.dtype("O"), b"\0" * 8),
    lambda: _plain_scalar(np.dtype("f8"), [1.0]),
], ids=["matrix", "object-typecode", "int-typecode", "object-dtype", "structured", "type", "object-scalar",
        "list-data"])
def test_numpy_stand_ins_refuse_anything_but_plain_data(call) -> None:
    with pytest.raises(_Refused):
        call()


def test_numpy_stand_ins_build_what_numpy_would() -> None:
    assert _plain_dtype("<f4", False, True) == np.dtype("<f4")
    assert _plain_scalar(np.dtype("<i8"), np.int64(199).tobytes()) == 199
    arr = _ndarray_reconstruct(np.ndarray, (0,), b"b")
    assert type(arr) is np.ndarray and arr.dtype == np.int8
