"""Training data: the official processed layout, a studio's own captures, and their validation.

Official layout (spec: scantalk-training.md §a), under one folder DIR holding any of
  vocaset/   wav/<subject>_<sentence>.wav, vertices_npy/<same>.npy (60 fps, taken [::2]),
             templates.pkl (subject → (5023, 3)), flame_model/FLAME_sample.ply (faces),
             FLAME_lips_idx.mat (1-based `lips_idx`), upper_mask.npy
  Biwi_6/    wav/, vertices/ (25 fps), templates/<subject>.obj (faces: templates/F1.obj),
             mouth_indices.npy, upper_indices.npy; emotional sentences (4th character 'e') skipped
  Multiface/ wav/, vertices/ (30 fps), templates/<id>.ply (faces: templates/20180227.ply),
             mouth_indices.npy, upper_indices.npy
Subject ids and split lists are the official ones. A WAV without ground truth is dropped as the
official loader drops it; everything else wrong is an error.

Studio layout: a folder with `manifest.json`:
  {"template": "neutral.ply", "fps": 30, "lips": "lips.npy", "upper": "upper.npy",
   "clips": [{"motion": "take1.npy", "audio": "take1.wav", "split": "train"}, ...]}
`template` is any mesh (any topology, any vertex order; the motion is in its vertex order); a
motion is a (T, V, 3) / (T, 3V) `.npy`, a `.pc2` point cache or a folder of PLY frames; `fps` is the
motion's rate: 30 or 25 (the network's rates) or 60 (taken [::2], as VOCA); `lips`/`upper` are
0-based vertex-index `.npy` files, needed by the masked loss / the FDD metric only; `split` is
train (default), val or test.

`open_data` reads only headers and templates; `validate` then reads every clip once and reports
every problem at once, with the file named, before any training starts.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import pickletools
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DataError, ScanTalkError
from ..mesh.npyfile import read_npy
from .matfile import read_mat_numeric

#: The official split lists (scantalk_train.py's defaults), all datasets together.
OFFICIAL_SPLITS = {
    "train": ("FaceTalk_170728_03272_TA FaceTalk_170904_00128_TA FaceTalk_170725_00137_TA FaceTalk_170915_00223_TA "
              "FaceTalk_170811_03274_TA FaceTalk_170913_03279_TA FaceTalk_170904_03276_TA FaceTalk_170912_03278_TA "
              "F1 F2 F3 F4 F5 F6 M1 M2 M3 M4 "
              "20171024 20180226 20180227 20180406 20180418 20180426 20180510 20180927 20190529").split(),
    "val": "FaceTalk_170811_03275_TA FaceTalk_170908_03277_TA F7 M5 20190828 20190521".split(),
    "test": "FaceTalk_170809_00138_TA FaceTalk_170731_00024_TA F8 M6 20181017 20180105".split(),
}
MANIFEST = "manifest.json"
#: Audio samples (16 kHz) HuBERT needs for one 50 Hz feature.
MIN_SAMPLES = 400


@dataclass(frozen=True)
class DatasetKind:
    """One official dataset: folder, style (which sets the frame rate), files and sizes."""

    style: str  # 'vocaset' | 'BIWI' | 'multiface' (the string the official code passes to HuBERT)
    folder: str
    fps: int
    gt_step: int  # 2: 60 fps ground truth taken [::2]
    n_vertices: int
    vertices_dir: str


KINDS = (
    DatasetKind("vocaset", "vocaset", 30, 2, 5023, "vertices_npy"),
    DatasetKind("BIWI", "Biwi_6", 25, 1, 3895, "vertices"),
    DatasetKind("multiface", "Multiface", 30, 1, 5471, "vertices"),
)
STYLE_OF_FPS = {30: "vocaset", 25: "BIWI", 60: "vocaset"}


@dataclass
class Subject:
    """A neutral template and what is computed from it once (operators: `operators()` in loop.py)."""

    dataset: str
    name: str
    vertices: np.ndarray  # (V, 3) as loaded (the official loaders' dtype)
    faces: np.ndarray  # (F, 3) int64
    lips: np.ndarray | None = None  # 0-based
    upper: np.ndarray | None = None  # 0-based
    source: str = ""

    @property
    def key(self) -> str:
        return f"{self.dataset}/{self.name}"


@dataclass(frozen=True)
class Sample:
    """One sentence: its audio, its ground-truth motion and its subject."""

    name: str  # file stem
    dataset: str  # folder name ('vocaset', 'Biwi_6', 'Multiface') or 'studio'
    style: str
    fps: int
    subject: str  # Subject.key
    wav: Path
    motion: Path
    gt_step: int = 1
    split: str = "train"

    @property
    def key(self) -> str:
        return f"{self.dataset}/{self.name}"


@dataclass
class Data:
    """Everything found under DIR, before any clip is read."""

    root: Path
    samples: list[Sample] = field(default_factory=list)
    subjects: dict[str, Subject] = field(default_factory=dict)
    dropped: list[str] = field(default_factory=list)  # WAVs without ground truth (dropped as official)
    layout: str = "official"

    def split(self, name: str) -> list[Sample]:
        return [s for s in self.samples if s.split == name]


# ------------------------------------------------------------------------------ safe reading


def _latin1_bytes(text: object = "", encoding: str = "latin1") -> bytes:
    """What a protocol-2 pickle written by Python 3 calls as `_codecs.encode(text, 'latin1')` to carry a bytes
    object (a numpy array's data): only that call, never another codec or argument."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise pickle.UnpicklingError(f"_codecs.encode({type(text).__name__}, {encoding!r}) is not allowed "
                                     "(only latin1 text, as pickle protocol 2 writes bytes)")
    return text.encode("latin1")


def _empty_bytes(*args: object) -> bytes:
    """Protocol 2's `bytes()` for an empty bytes object (an empty array's data); any argument is refused."""
    if args:
        raise pickle.UnpicklingError("bytes(...) with arguments is not allowed (only the empty bytes object)")
    return b""


class _NumpyOnly(pickle.Unpickler):
    """Unpickles plain containers and numeric numpy arrays only: templates.pkl is data, never code.

    Every protocol writes arrays through `numpy.core.multiarray._reconstruct`, `numpy.ndarray` and `numpy.dtype`
    (numpy 2: `numpy._core`); protocol 2 from Python 3 also carries the array's bytes through
    `_codecs.encode(text, 'latin1')` (and `bytes()` when empty), which resolve to the two narrow stand-ins above.
    Any other global — os.system, builtins.eval, getattr — is refused before anything is called.
    """

    _ALLOWED = {("numpy", "ndarray"), ("numpy", "dtype"), ("collections", "OrderedDict"),
                ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
                ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
                ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer")}  # protocol 5
    _STAND_INS = {("_codecs", "encode"): _latin1_bytes, ("builtins", "bytes"): _empty_bytes,
                  ("__builtin__", "bytes"): _empty_bytes}

    def find_class(self, module: str, name: str) -> object:
        if (module, name) in self._STAND_INS:
            return self._STAND_INS[(module, name)]
        if (module, name) in self._ALLOWED or (module.startswith("numpy.dtypes") and name.endswith("DType")):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"{module}.{name} is not allowed (only numpy arrays and plain containers)")


def read_templates_pkl(path: Path) -> dict[str, np.ndarray]:
    """VOCA's templates.pkl (latin1 pickle of subject → (V, 3)), refusing anything but numeric arrays."""
    try:
        data = Path(path).read_bytes()
        # Every opcode parsed first, nothing run: a length (of bytes, a string, a frame) that claims more than
        # the file holds is refused here instead of being allocated by the unpickler before it reads.
        for _ in pickletools.genops(data):
            pass
        obj = _NumpyOnly(io.BytesIO(data), encoding="latin1").load()
    except FileNotFoundError:
        raise DataError(f"{path} not found: the VOCA templates are needed; put templates.pkl there") from None
    except MemoryError:
        raise
    except (OSError, pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, KeyError,
            IndexError, OverflowError, RecursionError, UnicodeError, struct.error) as exc:
        # a damaged pickle fails in all of these ways; none of them ran anything outside the allowlist
        raise DataError(f"{path} cannot be read safely ({type(exc).__name__}: {str(exc)[:200]}); it must be a "
                        "pickle of subject → vertex array") from None
    if not isinstance(obj, dict) or not all(isinstance(v, np.ndarray) for v in obj.values()):
        raise DataError(f"{path} is not a dict of subject → (V, 3) vertex arrays")
    out = {}
    for k, v in obj.items():
        if v.dtype.kind not in "fiu" or v.size == 0 or v.size % 3:
            raise DataError(f"{path}: the template of {k!r} is a {v.dtype} array of shape {v.shape}, "
                            "not (V, 3) vertex positions")
        if not np.isfinite(v).all():
            raise DataError(f"{path}: the template of {k!r} has NaN or infinite coordinates")
        out[str(k)] = v
    return out


def read_mesh(path: Path):
    from ..mesh.meshio import load_mesh

    try:
        return load_mesh(path)
    except ScanTalkError as exc:
        raise DataError(f"{path}: {exc}") from None


def vertex_indices(path: Path, what: str, n_vertices: int) -> np.ndarray:
    """0-based vertex indices from a .npy, or from a .mat's 1-based `lips_idx` (VOCA)."""
    if not path.is_file():
        raise DataError(f"{path} not found: the {what} vertex indices are needed; put the file there")
    try:
        if path.suffix.lower() == ".mat":
            raw = _mat_lips(path)
        else:
            raw = read_npy(path, DataError, f"the {what} indices")
    except DataError:
        raise
    except MemoryError:
        raise
    except Exception as exc:  # noqa: BLE001 - scipy's and numpy's readers fail on a damaged file in many ways
        raise DataError(f"{path} cannot be read as vertex indices ({type(exc).__name__}: {str(exc)[:200]})") \
            from None
    if not isinstance(raw, np.ndarray) or raw.dtype.kind not in "iuf":
        raise DataError(f"{path} holds {getattr(raw, 'dtype', 'no array')}, not the {what} vertex indices")
    raw = raw.reshape(-1)
    if raw.dtype.kind == "f" and not (np.isfinite(raw).all() and np.array_equal(raw, np.round(raw))):
        raise DataError(f"{path}: the {what} indices must be whole numbers (found NaN, infinity or a fraction)")
    if raw.size and (raw.min() < -2**62 or raw.max() > 2**62):
        raise DataError(f"{path}: the {what} indices must lie in [0, {n_vertices - 1}]")
    idx = raw.astype(np.int64) - (1 if path.suffix.lower() == ".mat" else 0)
    if idx.size == 0 or idx.min() < 0 or idx.max() >= n_vertices:
        raise DataError(f"{path}: the {what} indices must lie in [0, {n_vertices - 1}] (0-based .npy; 1-based .mat)")
    return idx


def _mat_lips(path: Path) -> object:
    """VOCA's FLAME_lips_idx.mat's `lips_idx` (1-based), as stored (train/matfile.py: never scipy's reader,
    which can crash the process on a damaged file)."""
    mat = read_mat_numeric(path)
    if mat.get("lips_idx") is None:
        raise DataError(f"{path} has no numeric lips_idx variable (VOCA's FLAME_lips_idx.mat holds the 1-based lip "
                        "indices)")
    return mat["lips_idx"]


# --------------------------------------------------------------------------- official layout


def _subject_of(kind: DatasetKind, stem: str) -> str:
    if kind.style == "vocaset":
        return "_".join(stem.split("_")[:-1])
    return stem.split("_")[0]


def _walk_wavs(folder: Path) -> list[Path]:
    out = []
    for dirpath, _dirs, files in os.walk(folder):
        out += [Path(dirpath) / f for f in files if f.lower().endswith(".wav")]
    return sorted(out)


def _official(root: Path, kind: DatasetKind, data: Data) -> None:
    base = root / kind.folder
    if kind.style == "vocaset":
        faces = read_mesh(base / "flame_model" / "FLAME_sample.ply").triangles
        templates = read_templates_pkl(base / "templates.pkl")
        lips_file, upper_file = base / "FLAME_lips_idx.mat", base / "upper_mask.npy"
    else:
        faces_file = base / "templates" / ("F1.obj" if kind.style == "BIWI" else "20180227.ply")
        faces = read_mesh(faces_file).triangles
        templates = {}
        for p in sorted((base / "templates").glob("*")):
            if p.suffix.lower() in (".obj", ".ply"):
                templates[p.stem] = read_mesh(p).vertices
        lips_file, upper_file = base / "mouth_indices.npy", base / "upper_indices.npy"
    lips = vertex_indices(lips_file, "lip", kind.n_vertices) if lips_file.exists() else None
    upper = vertex_indices(upper_file, "upper-face", kind.n_vertices) if upper_file.exists() else None
    for wav in _walk_wavs(base / "wav"):
        stem = wav.stem
        if kind.style == "BIWI" and len(stem) > 3 and stem[3] == "e":
            continue
        motion = base / kind.vertices_dir / wav.name.replace("wav", "npy")
        if not motion.exists():
            data.dropped.append(str(wav))
            continue
        subject = _subject_of(kind, stem)
        key = f"{kind.folder}/{subject}"
        if key not in data.subjects:
            if subject not in templates:
                raise DataError(f"{wav}: no template for subject {subject!r} in {base}; add it to the templates")
            data.subjects[key] = Subject(kind.folder, subject, np.asarray(templates[subject]), faces,
                                         lips, upper, str(base))
        data.samples.append(Sample(stem, kind.folder, kind.style, kind.fps, key, wav, motion, kind.gt_step))


# ----------------------------------------------------------------------------- studio layout


def _studio(root: Path, data: Data) -> None:
    path = root / MANIFEST
    try:
        m = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise DataError(f"{path} cannot be read as JSON ({exc})") from None
    if not isinstance(m, dict) or "template" not in m or not isinstance(m.get("clips"), list):
        raise DataError(f"{path} needs \"template\" (a mesh file) and \"clips\" (a list of motion/audio pairs)")
    fps = m.get("fps", 30)
    if fps not in STYLE_OF_FPS:
        raise DataError(f"{path}: fps {fps!r} is not 25, 30 or 60 (the network runs at 30 or 25 fps)")
    mesh = read_mesh(root / m["template"])
    v = mesh.vertices.shape[0]
    lips = vertex_indices(root / m["lips"], "lip", v) if m.get("lips") else None
    upper = vertex_indices(root / m["upper"], "upper-face", v) if m.get("upper") else None
    name = str(m.get("subject", "studio"))
    data.subjects[f"studio/{name}"] = Subject("studio", name, mesh.vertices, mesh.triangles, lips, upper,
                                              str(root / m["template"]))
    for i, clip in enumerate(m["clips"]):
        if not isinstance(clip, dict) or "motion" not in clip or "audio" not in clip:
            raise DataError(f"{path}: clip {i} needs \"motion\" and \"audio\"")
        split = clip.get("split", "train")
        if split not in ("train", "val", "test"):
            raise DataError(f"{path}: clip {i} has split {split!r}; use train, val or test")
        motion = root / clip["motion"]
        stem = motion.stem if motion.suffix else motion.name
        data.samples.append(Sample(stem, "studio", STYLE_OF_FPS[fps], 30 if fps == 60 else fps, f"studio/{name}",
                                   root / clip["audio"], motion, 2 if fps == 60 else 1, split))
    data.layout = "studio"


# --------------------------------------------------------------------------------- entry point


def open_data(root: str | os.PathLike[str], train_subjects: list[str] | None = None,
              val_subjects: list[str] | None = None, test_subjects: list[str] | None = None) -> Data:
    """Find every sample under `root` and assign splits (by subject; studio: by the manifest)."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"data folder not found: {root}")
    data = Data(root=root)
    if (root / MANIFEST).is_file():
        _studio(root, data)
        return data
    kinds = [k for k in KINDS if (root / k.folder).is_dir()]
    if not kinds:
        raise DataError(f"{root} holds neither {MANIFEST} (a studio's captures) nor any of the official dataset "
                        f"folders ({', '.join(k.folder for k in KINDS)})")
    for kind in kinds:
        _official(root, kind, data)
    if not data.samples:
        raise DataError(f"no sentence under {root} has both a WAV and its ground truth")
    names = {s.subject.split("/", 1)[1] for s in data.samples}
    lists = {"train": train_subjects, "val": val_subjects, "test": test_subjects}
    given = any(v is not None for v in lists.values())
    if not given and not names & set(sum(OFFICIAL_SPLITS.values(), [])):
        lists = {"train": sorted(names), "val": [], "test": []}  # no official subject: every subject trains
    else:
        lists = {k: (v if v is not None else (OFFICIAL_SPLITS[k] if not given else [])) for k, v in lists.items()}
    split_of = {}
    for split in ("test", "val", "train"):
        for subj in lists[split]:
            split_of[subj] = split
    data.samples = [Sample(s.name, s.dataset, s.style, s.fps, s.subject, s.wav, s.motion, s.gt_step,
                           split_of[s.subject.split("/", 1)[1]])
                    for s in data.samples if s.subject.split("/", 1)[1] in split_of]
    return data


# ------------------------------------------------------------------------------ clip reading


def read_motion(path: Path, n_vertices: int | None = None) -> np.ndarray:
    """A motion file as float32 (T, V, 3): .npy ((T, V, 3) or (T, 3V)), .pc2, or a folder of PLY frames."""
    if path.is_dir():
        frames = sorted(p for p in path.iterdir() if p.suffix.lower() == ".ply")
        if not frames:
            raise DataError(f"{path} is a folder without .ply frames")
        verts = [read_mesh(p).vertices for p in frames]
        odd = [p for p, v in zip(frames, verts) if len(v) != len(verts[0])]
        if odd:
            raise DataError(f"{odd[0]}: {len(verts[frames.index(odd[0])])} vertices, but {frames[0].name} has "
                            f"{len(verts[0])}; every frame of {path} must be the same mesh")
        arr = np.stack(verts).astype(np.float32)
        _check_finite(arr, path)  # float64 coordinates beyond float32's range become infinite
        return arr
    if not path.is_file():
        raise DataError(f"motion file not found: {path}")
    if path.suffix.lower() == ".pc2":
        from ..formats.frames import read_pc2

        try:
            arr = read_pc2(path)[0]
        except ScanTalkError as exc:
            raise DataError(str(exc)) from None
        _check_finite(arr, path)
        return arr
    arr = read_npy(path, DataError, "motion file")
    if arr.ndim == 2 and arr.shape[1] % 3 == 0 and arr.shape[1]:
        arr = arr.reshape(arr.shape[0], -1, 3)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype.kind != "f":
        raise DataError(f"{path} holds a {arr.dtype} array of shape {arr.shape}; (T, V, 3) or (T, 3V) floats expected")
    arr = arr.astype(np.float32)
    _check_finite(arr, path)
    return arr


def _check_finite(frames: np.ndarray, path: Path) -> None:
    from ..formats.frames import first_nonfinite_frame

    bad = first_nonfinite_frame(frames)
    if bad is not None:
        raise DataError(f"{path}: NaN or infinite positions, first in frame {bad}; fix or re-export the motion")


def ground_truth(sample: Sample) -> np.ndarray:
    """The sample's (T, V, 3) float32 ground truth at the network's rate ([::2] for 60 fps)."""
    return np.ascontiguousarray(read_motion(sample.motion)[::sample.gt_step])


def audio(sample: Sample) -> np.ndarray:
    """The normalised 16 kHz mono waveform (the official wav2vec2 processor's normalisation)."""
    from ..audio.waveform import load_audio

    try:
        return load_audio(sample.wav)
    except ScanTalkError as exc:
        raise DataError(f"{sample.wav}: {exc}") from None


def validate(data: Data, samples: list[Sample], need_lips: bool = False, limit: int = 20) -> None:
    """Read every clip once; raise one DataError listing every problem (the file named in each)."""
    problems: list[str] = []
    for subj in {s.subject for s in samples}:
        if need_lips and data.subjects[subj].lips is None:
            problems.append(f"{data.subjects[subj].source}: no lip indices for {subj} (the masked loss needs them)")
    for s in samples:
        n_v = int(data.subjects[s.subject].vertices.shape[0])
        if not s.wav.is_file():
            problems.append(f"{s.wav}: the WAV for {s.motion.name} is missing")
        else:
            try:
                n = audio(s).shape[0]
                if n < MIN_SAMPLES:
                    problems.append(f"{s.wav}: {n} samples at 16 kHz, shorter than HuBERT's 25 ms window")
            except DataError as exc:
                problems.append(str(exc))
        try:
            gt = ground_truth(s)
        except DataError as exc:
            problems.append(str(exc))
            continue
        if gt.shape[1] != n_v:
            problems.append(f"{s.motion}: {gt.shape[1]} vertices, but its template {s.subject} has {n_v}")
        if gt.shape[0] < 1:
            problems.append(f"{s.motion}: no frame at {s.fps} fps (the clip is shorter than one frame)")
        bad = np.flatnonzero(~np.isfinite(gt).all(axis=(1, 2)))
        if bad.size:
            problems.append(f"{s.motion}: NaN or infinite positions in {bad.size} frame(s), first frame {bad[0]}")
    if problems:
        more = f" ... and {len(problems) - limit} more" if len(problems) > limit else ""
        raise DataError(f"{len(problems)} problem(s) in the data under {data.root}, nothing was trained; fix them "
                        "and run again: " + " | ".join(problems[:limit]) + more)
