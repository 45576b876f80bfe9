"""The solved weights out, for game engines and other tools, chosen by the output's suffix.

- `.json`: {"fps", "names" (the rig's own, rig order), "arkit" (ARKit name or null per key), "weights"
  ([K floats] × T), "residual_mm" ({"max", "rms"}, or null when the network's scale is unknown),
  "residual_units" (the same in the rig's units), "residual_frames" ({"units", "max": [T], "rms": [T]}),
  "no_effect" (keys left out)}.
- `.csv`: Live Link Face's layout (Epic's iPhone app, read by Unreal and the Blender/Maya/MotionBuilder
  importers): `Timecode`, `BlendShapeCount`, the 52 ARKit columns in ARKit's order (Live Link's spelling),
  then the 9 head and eye columns (0 here). A channel two keys feed (browInnerUp_L/_R) gets their mean;
  keys with no ARKit name have no column (a warning lists them). Written with the csv module.
- `.glb`: the rig with a weights animation (frame i at i / fps, LINEAR), the keys' names kept. A glTF rig is
  written back as itself (every node, material and texture kept) with one animation added; an .npz rig as a
  mesh with its keys as morph targets (formats/gltf.py's writer). With a head turn (issue 20's head motion,
  issue 26's nods) the mesh hangs from a `ScanTalk_head` node whose rotation the same animation keys, about
  the neck's pivot (formats/gltf.with_turning_mesh), so a glTF viewer shows the head move.
Every file is written atomically (formats/atomic.py).
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from ..errors import OutputError, RigError
from ..formats.atomic import atomic_write
from ..formats.gltf import FLOAT, glb_container, morph_glb_bytes, quaternions_xyzw, with_turning_mesh
from .names import ARKIT_NAMES, HEAD_AND_EYE_COLUMNS, LIVE_LINK_NAMES
from .rigfile import GltfDoc, RigFile
from .solver import RigSolve

SUFFIXES = (".json", ".csv", ".glb")


def check_weights_output(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise OutputError(f"a solve writes .json, .csv (Live Link Face) or .glb, not "
                          f"{path.suffix or 'a name without a suffix'} ({path})")
    return path


def write_weights(path: str | Path, result: RigSolve, rig_file: RigFile | None = None,
                  head_and_eyes: dict[str, np.ndarray] | None = None,
                  head_turn: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[Path, list[str]]:
    """Write `result` by the suffix of `path`; returns (path, warnings). `head_and_eyes`: Live Link head and eye
    columns (name -> (T,) radians, issue 20's head motion and gaze): in the .csv (the others stay 0) and, under
    "head_and_eyes", in the .json. `head_turn`: (pivot (3,), rotations (T, 3, 3)) in the rig's coordinates,
    the head's turn per frame: a node rotation in the .glb."""
    path = check_weights_output(path)
    suffix = path.suffix.lower()
    if suffix == ".json":
        return atomic_write(path, lambda fh: fh.write(weights_json(result, head_and_eyes).encode("utf-8"))), []
    if suffix == ".csv":
        text, warnings = live_link_csv(result, head_and_eyes)
        return atomic_write(path, lambda fh: fh.write(text.encode("utf-8"))), warnings
    if rig_file is None:
        raise OutputError("a .glb output needs the rig's mesh; write .json or .csv instead")
    data = rig_glb_bytes(rig_file, result)
    warnings = []
    if head_turn is not None:
        if rig_file.gltf is not None and any("skin" in n for n in rig_file.gltf.doc.get("nodes", [])
                                             if n.get("mesh") == rig_file.gltf.mesh):
            warnings.append("the rig's mesh is skinned, and a glTF viewer turns a skinned mesh by its joints only: "
                            "the head's rotation is left out of the .glb (it is in the .csv's and .json's head columns)")
        else:
            pivot, rotations = head_turn
            data = with_turning_mesh(data, pivot, quaternions_xyzw(rotations))
    return atomic_write(path, lambda fh: fh.write(data)), warnings


def weights_json(result: RigSolve, head_and_eyes: dict[str, np.ndarray] | None = None) -> str:
    """The solve as JSON; with `head_and_eyes`, those Live Link columns too (name -> T radians, as in the .csv)."""
    doc = {
        "fps": result.fps,
        "names": list(result.names),
        "arkit": list(result.match.arkit),
        "weights": [[round(float(w), 6) for w in row] for row in result.weights],
        "residual_mm": result.residual_mm.summary() if result.residual_mm is not None else None,
        "residual_units": result.residual.summary(),
        "residual_frames": _frames(result),
        "no_effect": list(result.no_effect),
    }
    if head_and_eyes:
        doc["head_and_eyes"] = {name: [round(float(v), 7) for v in values] for name, values in head_and_eyes.items()}
    return json.dumps(doc, indent=None, separators=(",", ":")) + "\n"


def _frames(result: RigSolve) -> dict:
    """The residual of each frame, in mm of the network's space when known, else in the rig's units."""
    res, units = (result.residual_mm, "mm") if result.residual_mm is not None else (result.residual, "rig units")
    # 7 significant digits, not 6 decimals: a rig-exact solve's residual is a few hundredths of a mm.
    return {"units": units, "max": [float(f"{v:.7g}") for v in res.frame_max],
            "rms": [float(f"{v:.7g}") for v in res.frame_rms]}


def arkit_columns(result: RigSolve) -> np.ndarray:
    """(T, 52) weights per ARKit channel, ARKit order: the mean of the keys that feed it, 0 where none does."""
    out = np.zeros((len(result.weights), len(ARKIT_NAMES)), dtype=np.float64)
    for name, keys in result.match.channel_keys().items():
        out[:, ARKIT_NAMES.index(name)] = result.weights[:, list(keys)].mean(axis=1)
    return out


def timecode(frame: int, fps: float) -> str:
    """Live Link Face's `HH:MM:SS:FF.mmm` (FF the frame within the second), from 00:00:00:00.000."""
    seconds = frame / fps
    whole = int(seconds)
    within = round((seconds - whole) * fps, 6)
    ff = int(within)
    h, rem = divmod(whole, 3600)
    m, s = divmod(rem, 60)
    return f"{h:02d}:{m:02d}:{s:02d}:{ff:02d}.{int(round((within - ff) * 1000)) % 1000:03d}"


def live_link_csv(result: RigSolve, head_and_eyes: dict[str, np.ndarray] | None = None) -> tuple[str, list[str]]:
    """(CSV text, warnings): 61 columns after Timecode and BlendShapeCount, one row per frame; the head and eye
    columns from `head_and_eyes` (name -> (T,) radians) where given, else 0."""
    columns = arkit_columns(result)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["Timecode", "BlendShapeCount", *LIVE_LINK_NAMES, *HEAD_AND_EYE_COLUMNS])
    count = len(LIVE_LINK_NAMES) + len(HEAD_AND_EYE_COLUMNS)
    extra = head_and_eyes or {}
    head = np.zeros((len(columns), len(HEAD_AND_EYE_COLUMNS)))
    for j, name in enumerate(HEAD_AND_EYE_COLUMNS):
        if name in extra:
            head[:, j] = np.asarray(extra[name], dtype=np.float64)
    for i, row in enumerate(columns):
        writer.writerow([timecode(i, result.fps), count, *(f"{v:.6g}" for v in row), *(f"{v:.6g}" for v in head[i])])
    warnings = []
    if result.match.without_arkit:
        warnings.append(f"{len(result.match.without_arkit)} keys have no ARKit name and no column in the CSV: "
                        f"{', '.join(result.match.without_arkit)} (a --map JSON can name them)")
    return buf.getvalue(), warnings


def rig_glb_bytes(rig_file: RigFile, result: RigSolve) -> bytes:
    if rig_file.gltf is not None:
        return _animated_copy(rig_file.gltf, result)
    if rig_file.triangles is None or len(rig_file.triangles) == 0:
        raise RigError(f"the rig {rig_file.path.name} has no faces, so it cannot be written as a .glb; "
                       "add its triangles (or poly_counts/poly_indices) to the .npz, or write .json/.csv")
    rig = rig_file.rig
    return morph_glb_bytes(rig.neutral, rig_file.triangles, list(rig.names), rig.deltas, result.weights,
                           result.fps, name=rig_file.path.stem or "ScanTalk")


def _animated_copy(gltf: GltfDoc, result: RigSolve) -> bytes:
    """The glTF as it was, its buffers merged into the one BIN a .glb holds, with the weights animation added."""
    doc = json.loads(json.dumps(gltf.doc))  # a deep copy: the RigFile stays as read
    blobs: list[bytes] = []
    bases = []
    offset = 0
    for buf in gltf.buffers:
        bases.append(offset)
        pad = (-len(buf)) % 4
        blobs.append(buf + b"\0" * pad)
        offset += len(buf) + pad
    for view in doc.get("bufferViews", []):
        view["byteOffset"] = view.get("byteOffset", 0) + bases[view["buffer"]]
        view["buffer"] = 0
    times = (np.arange(len(result.weights), dtype=np.float64) / result.fps).astype("<f4")
    weights = np.ascontiguousarray(result.weights, dtype="<f4").reshape(-1)
    views = doc.setdefault("bufferViews", [])
    accessors = doc.setdefault("accessors", [])
    new = []
    for data in (times, weights):
        raw = data.tobytes()
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(raw)})
        blobs.append(raw + b"\0" * ((-len(raw)) % 4))
        offset += len(raw) + (-len(raw)) % 4
        accessors.append({"bufferView": len(views) - 1, "componentType": FLOAT, "count": int(data.size),
                          "type": "SCALAR"})
        new.append(len(accessors) - 1)
    accessors[new[0]].update(min=[float(times.min())], max=[float(times.max())])
    nodes = [i for i, node in enumerate(doc.get("nodes", [])) if node.get("mesh") == gltf.mesh]
    if not nodes:
        raise RigError("the rig's mesh is in no node of the glTF scene, so nothing could play its weights")
    doc.setdefault("animations", []).append({
        "name": "ScanTalk_speech",
        "samplers": [{"input": new[0], "output": new[1], "interpolation": "LINEAR"}],
        "channels": [{"sampler": 0, "target": {"node": n, "path": "weights"}} for n in nodes],
    })
    binary = b"".join(blobs)
    doc["buffers"] = [{"byteLength": len(binary)}]
    return glb_container(doc, binary)
