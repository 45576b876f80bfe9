"""Command line: `python -m scantalk_addon animate|align|solve|batch|install-weights|inspect-checkpoint|train|evaluate`.

Contract (scripts and the CI depend on it):
* exit 0 on success; exit 2 with ONE line ``error: <message>`` on stderr for every user error
  (`ScanTalkError`, bad arguments) — never a traceback for those; 130 when interrupted;
  `batch` exits 1 when some rows failed (batch_command.py).
* nothing is written unless the whole run succeeds (formats.py writes atomically).
* with ``--timings`` the last line on stderr is one JSON object
  ``{"load", "audio", "operators", "network", "write"}`` in seconds (.npy/.pc2 are written while the
  network runs, formats.FrameStream: their "write" is the final sync and rename).
Heavy modules (torch, the pipeline) are imported only when a command needs them, so ``--help``
and ``--version`` are instant.

Why one file of ~600 lines: it is the one argparse tree and its dispatch, and `animate` and `solve` share
their options, their error contract and the rig path (`animate --rig` runs the network and then the solve),
so they are read together. The work itself lives in the rooms (`batch` runs in batch/command.py);
`train`/`evaluate`, whose options are their own, register them from train/command.py, as the next
command with options of its own should.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from .errors import ScanTalkError
from .net.styles import canonical_style

if TYPE_CHECKING:
    from .align.headfit import HeadFit

#: CLI spelling (lower case) → the pipeline's canonical style name.

PROG = "python -m scantalk_addon"


def version() -> str:
    """The extension's version: the package's `__version__`, else blender_manifest.toml, else 'unknown'."""
    try:
        from . import __version__  # type: ignore[attr-defined]

        return str(__version__)
    except ImportError:
        pass
    here = Path(__file__).resolve().parent
    for manifest in (here / "blender_manifest.toml", here.parent / "blender_manifest.toml"):
        try:
            for line in manifest.read_text(encoding="utf-8").splitlines():
                key, _, value = line.partition("=")
                if key.strip() == "version":
                    return value.strip().strip("\"'")
        except OSError:
            continue
    return "unknown"


class _Parser(argparse.ArgumentParser):
    """argparse, but errors are the one-line `error: ...` + exit 2 of the rest of the CLI."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"error: {message} (see `{self.prog} --help`)\n")


def _style(value: str) -> str:
    try:
        return canonical_style(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _strength(value: str) -> float:
    from .mesh.region import STRENGTH_RANGE

    lo, hi = STRENGTH_RANGE
    try:
        x = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {value!r}") from None
    if not lo <= x <= hi:
        raise argparse.ArgumentTypeError(f"{value} is outside {lo:g}..{hi:g} (1 = the network's own motion)")
    return x


def _proxy(value: str) -> int:
    from .errors import MeshError
    from .mesh.proxy import parse_setting

    try:
        return parse_setting(value)
    except MeshError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _align(value: str) -> str:
    """An --align value: a mode name (case-insensitive) or the path of a .json alignment."""
    from .align.alignment import ALIGN_MODES

    if value.lower() in ALIGN_MODES:
        return value.lower()
    if value.lower().endswith(".json"):
        return value
    raise argparse.ArgumentTypeError(f"invalid choice: {value!r} (choose from {', '.join(ALIGN_MODES)} "
                                     "or the path of a .json alignment written by `align`)")


def build_parser() -> argparse.ArgumentParser:

    parser = _Parser(prog=PROG, description="Animate a face mesh from speech with ScanTalk.")
    parser.add_argument("--version", action="version", version=f"ScanTalk for Blender {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    an = sub.add_parser(
        "animate",
        help="animate a mesh from an audio file",
        description="Animate MESH (PLY/OBJ/OFF, vertex order kept) from the speech in AUDIO (WAV; FLAC, OGG, MP3 with soundfile).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=(
            "output formats (by --output):\n"
            "  *.npy   float32 array (frames, vertices, 3) of absolute positions (default)\n"
            "  *.pc2   PointCache2, for Blender's Mesh Cache modifier\n"
            "  *.glb   glTF 2.0 binary: the mesh (vertex order kept), K morph targets + ScanTalk_Offset\n"
            "          and a LINEAR weights animation (weights in [0, 1]) at the style's frame rate\n"
            "          (audio not embedded)\n"
            "  *.npz   the same compact form as arrays: basis (K,V,3), weights (T,K), offset (V,3),\n"
            "          fps, k, errors\n"
            "  DIR/    a folder (trailing slash or no suffix) with frame_0000.ply, ... one per frame\n"
            "the default --output is <mesh stem>_<audio stem>.npy in the current directory.\n"
            "checkpoint lookup: --checkpoint, else $SCANTALK_CHECKPOINT, else the weights installed\n"
            "with `install-weights` (in the user cache; $SCANTALK_CACHE_DIR overrides it)."
        ),
    )
    an.add_argument("--mesh", metavar="MESH", help="neutral face mesh (.ply, .obj, .off); not with --rig")
    an.add_argument("--rig", metavar="RIG", default=None,
                    help="animate a character's own rig (.glb/.gltf with morph targets, or .npz) and solve the "
                         "motion onto its shape keys; --output is then .json, .csv (Live Link Face) or .glb "
                         "(see `solve`)")
    an.add_argument("--keys", metavar="NAME,NAME,...", default=None, help="with --rig: solve onto these keys only")
    an.add_argument("--map", metavar="MAP.json", default=None, help="with --rig: key name -> ARKit name (see `solve`)")
    an.add_argument("--solve-smoothing", type=float, default=None, metavar="L", help="with --rig: see `solve`")
    an.add_argument("--solve-symmetry", type=float, default=None, metavar="L", help="with --rig: see `solve`")
    an.add_argument("--audio", required=True, metavar="AUDIO", help="speech audio: .wav, or .flac/.ogg/.mp3 when the optional soundfile package is installed "
                    "(pip install soundfile)")
    an.add_argument("--checkpoint", metavar="CKPT", default=None,
                    help="ScanTalk checkpoint (.pth.tar); default: $SCANTALK_CHECKPOINT or the installed weights")
    an.add_argument("--style", type=_style, default="vocaset", metavar="{vocaset,multiface,biwi}",
                    help="speaking style (dataset) to imitate, case-insensitive; BIWI gives 25 fps, the others 30 fps "
                         "(default: vocaset)")
    an.add_argument("--align", type=_align, default="none", metavar="{none,blender,auto,T.json}",
                    help="space of the mesh: 'none' = already the network's (metres, Y up, facing +Z); "
                         "'blender' = Blender's Z up, facing -Y; 'auto' = estimate scale, rotation and position "
                         "from the head's shape (see `align`); T.json = a matrix written by `align` or by hand "
                         "(default: none)")
    an.add_argument("--region", metavar="FILE", default=None,
                    help="animate only part of the mesh: a .npy of vertex indices (int) or per-vertex weights "
                         "in [0, 1] (float, one per vertex); other vertices stay still, weights below 1 scale "
                         "the motion (e.g. the head of a full character, with a falloff at the neck)")
    an.add_argument("--strength", type=_strength, default=1.0, metavar="S",
                    help="scale the whole motion, 0..2 (default: 1)")
    an.add_argument("--proxy", type=_proxy, default="auto", metavar="{auto,off,N}",
                    help="high-resolution meshes: above N animated vertices, run the network on a proxy of "
                         "min(N, 10000) vertices and carry its motion to every vertex; 'auto' = 30000; "
                         "'off' = always the whole mesh (default: auto)")
    an.add_argument("--smoothing", type=float, default=0.0, metavar="N",
                    help="smooth the motion over N output frames (Gaussian FWHM, zero-phase: no lag); 0 = off")
    an.add_argument("--offset", type=int, default=0, metavar="N",
                    help="shift the animation by N frames against the sound; negative = earlier (default: 0)")
    an.add_argument("--blend-frames", type=int, default=0, metavar="N",
                    help="ease in from and out to the rest pose over N frames (default: 0)")
    an.add_argument("--max-keys", type=int, default=64, metavar="K",
                    help=".glb/.npz: at most K morph targets (default: 64)")
    an.add_argument("--max-error-mm", type=float, default=0.2, metavar="E",
                    help=".glb/.npz: max reconstruction error at every vertex and frame, in mm of the "
                         "network's (metric) space, whatever the mesh's units (default: 0.2)")
    an.add_argument("--output", "-o", metavar="OUT", default=None,
                    help="output file or folder (default: <mesh stem>_<audio stem>.npy in the current directory)")
    an.add_argument("--timings", action="store_true",
                    help="print the stage timings as a JSON object on the last line of stderr")
    an.add_argument("--no-cache", action="store_true",
                    help="recompute the geometry operators instead of using the on-disk cache")
    from .live.options import add_arguments as add_liveliness_arguments  # issue 20: argparse only

    add_liveliness_arguments(an)

    al = sub.add_parser(
        "align", help="estimate where a head mesh sits relative to the network's space; write T.json",
        description="Fit MESH as a head (units, up axis, facing, position) and write the similarity transform "
                    "mesh -> training space as JSON: {\"matrix\": 4x4 row-major, \"scale\", \"confidence\", "
                    "\"warnings\"}. Give it to `animate --align T.json` (edit it by hand if need be).")
    al.add_argument("--mesh", required=True, metavar="MESH", help="head mesh (.ply, .obj, .off)")
    al.add_argument("--output", "-o", required=True, metavar="T.json", help="where to write the transform")
    al.add_argument("--region", metavar="FILE", default=None,
                    help="fit only this part of the mesh: a .npy of vertex indices or per-vertex weights")

    _add_solve_parser(sub)

    iw = sub.add_parser("install-weights", help="validate a checkpoint and install it into the user cache",
                        description="Validate FILE as a ScanTalk checkpoint and copy it into the weights "
                                    "folder, where `animate` finds it without --checkpoint.")
    iw.add_argument("file", metavar="FILE", help="the downloaded .pth.tar checkpoint")

    ic = sub.add_parser("inspect-checkpoint", help="print what a checkpoint file holds (runs nothing from it)",
                        description="Print what FILE holds: format, top-level entries, where the weights are, "
                                    "parameter count, HuBERT size, extra entries, sha256, and whether ScanTalk "
                                    "can use it (exit 0) or not (exit 2, with the reason).")
    ic.add_argument("file", metavar="FILE", help="the .pth.tar checkpoint")
    ic.add_argument("--json", action="store_true", help="print the report as one JSON object")

    ba = sub.add_parser("batch", help="animate every row of a manifest on Dask; resumable",
                        description="Animate each row of MANIFEST (CSV or JSON lines: mesh, audio and optional "
                                    "style, align, output, strength, id; paths relative to the manifest) into DIR, "
                                    "on a Dask cluster. Rows already done with the same inputs are skipped; "
                                    "DIR/report.json and report.csv list every row. Exit 0: all rows done, "
                                    "1: some failed (see the report), 2: cannot start. Needs requirements-batch.txt.")
    ba.add_argument("manifest", metavar="MANIFEST", help="the .csv or .jsonl manifest")
    ba.add_argument("--out", required=True, metavar="DIR", help="output folder (outputs, report.json, report.csv)")
    ba.add_argument("--scheduler", default="local", metavar="local|ADDRESS",
                    help="'local' starts a cluster on this machine (default); tcp://HOST:8786 uses a running "
                         "`dask scheduler`")
    ba.add_argument("--workers", type=int, default=None, metavar="N", help="local worker processes (default: cores)")
    ba.add_argument("--threads-per-worker", type=int, default=None, metavar="N", help="local: default 1")
    ba.add_argument("--retries", type=int, default=0, metavar="N",
                    help="retry a row this many times after an unexpected error (default 0)")
    ba.add_argument("--checkpoint", metavar="CKPT", default=None, help="as for animate")
    ba.add_argument("--align", type=_align, default="none", metavar="{none,blender,auto,T.json}",
                    help="alignment of rows with an empty align cell (default: none)")

    from .train.command import add_commands as add_train_commands  # `train` and `evaluate` (issue 21)

    add_train_commands(sub)
    return parser


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _one_line(msg: str) -> str:
    return " ".join(str(msg).split())


class _Progress:
    """Prints a line on stderr each time the pipeline enters a new stage (keeps logs short)."""

    def __init__(self) -> None:
        self.stage: str | None = None

    def __call__(self, stage: str, fraction: float) -> None:
        if stage != self.stage:
            self.stage = stage
            _say(f"[{max(0.0, min(1.0, float(fraction))) * 100:3.0f}%] {stage}")


def _animate(args: argparse.Namespace) -> int:
    from .align.alignment import FIXED_MODES, space_warnings
    from .formats.compact_files import write_compact
    from .motion.compact import check_settings
    from .formats.frames import COMPACT_SUFFIXES, check_output_path, is_directory_output, stream_output, write_output
    from .mesh.meshio import load_mesh
    from .motion.controls import MotionControls
    from .paths import find_checkpoint

    motion = MotionControls(strength=args.strength, smoothing=args.smoothing, offset=args.offset,
                            blend_frames=args.blend_frames)
    max_error, max_keys = check_settings(args.max_error_mm * 1e-3, args.max_keys)
    if args.rig is not None or args.mesh is None:
        return _animate_rig(args, motion)

    t0 = time.perf_counter()
    mesh = load_mesh(args.mesh)
    region = None
    if args.region is not None:
        from .mesh.region import load_region

        region = load_region(args.region, len(mesh.vertices))
    t_mesh = time.perf_counter() - t0
    checkpoint = find_checkpoint(args.checkpoint)
    output = args.output
    if output is None:
        output = f"{Path(args.mesh).stem}_{Path(args.audio).stem}.npy"
    check_output_path(output)  # fail before minutes of compute, not after
    # liveliness (issue 20), checked before any compute: blinks, gaze, head motion need a rig output
    from .live import options as live_options

    live_options.settings_from(args, rig_output=getattr(args, "rig", None) is not None)
    followed = None if args.jaw_follow is None else live_options.load_followed(args.jaw_follow, len(mesh.vertices))
    audio = Path(args.audio)
    if not audio.is_file():
        from .errors import AudioError

        raise AudioError(f"audio file not found: {audio}; check the path" if not audio.exists()
                         else f"audio path is not a file: {audio}; give an audio file")

    from .pipeline import animate  # lazy: imports torch

    _say(f"mesh {args.mesh}: {len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles; "
         f"checkpoint {checkpoint}")
    head = mesh.vertices if region is None else mesh.vertices[region > 0]  # a body under the head is not the head
    if args.align in FIXED_MODES:
        for warning in space_warnings(head, args.align):
            _say(f"warning: {warning}")
    # .npy and .pc2 are written as the decoder goes (a 60-minute clip on FLAME is 6.5 GB of frames);
    # leaving this block without commit() — an error, Ctrl-C, out of memory — removes the temporary file
    stream = stream_output(output) if followed is None else None  # the jaw is fitted over the whole clip
    with stream if stream is not None else contextlib.nullcontext():
        anim = animate(
            mesh.vertices,
            mesh.triangles,
            str(audio),
            str(checkpoint),
            style=args.style,
            align=args.align,
            progress=_Progress(),
            use_cache=not args.no_cache,
            region=region,
            motion=motion,
            proxy=args.proxy,
            sink=stream,
            inner_shells=not args.keep_inner_shells,
        )
        if anim.left_out:
            _say(f"shells: {anim.left_out} (--keep-inner-shells keeps every part)")
        if followed is not None:
            anim.frames = live_options.jaw_followed(anim.frames, mesh.vertices, followed, anim.transform)
            _say(f"jaw follow: {len(followed)} vertices follow the jaw fitted from the chin")
        if anim.proxy_vertices is not None:
            _say(f"proxy: the network ran on {anim.proxy_vertices} vertices; their motion was carried to all "
                 f"{len(mesh.vertices)} (--proxy off for the whole mesh)")
        if anim.alignment is not None:
            _say(_fit_summary(anim.alignment))
        for warning in anim.warnings:
            _say(f"warning: {_one_line(warning)}")
        t1 = time.perf_counter()
        if not is_directory_output(output) and Path(output).suffix.lower() in COMPACT_SUFFIXES:
            import warnings

            with warnings.catch_warnings(record=True) as caught:  # the key-cap warning, as one `warning:` line
                warnings.simplefilter("always", UserWarning)
                written, result = write_compact(output, anim.frames, mesh.vertices, mesh.triangles, anim.fps,
                                                max_error=max_error, max_k=max_keys, scale=anim.scale)
            for w in caught:
                _say(f"warning: {_one_line(str(w.message))}")
            _say(f"compact: {result.k} keys{' + offset' if result.has_offset else ''}, "
                 f"max error {result.max_error_m * 1e3:.3f} mm "
                 f"(target {max_error * 1e3:g} mm), rms {result.rms_error * anim.scale * 1e3:.4f} mm")
        elif stream is not None:
            written = stream.commit()
        else:
            written = write_output(output, anim.frames, mesh.triangles)
        t_write = time.perf_counter() - t1
    n_frames = anim.n_frames
    _say(f"wrote {n_frames} frames at {anim.fps} fps ({n_frames / anim.fps:.2f} s, style {args.style}) to {written}")
    if args.timings:
        t = anim.timings
        timings = {
            "load": round(t_mesh + float(t.get("load", 0.0)), 4),
            "audio": round(float(t.get("audio", 0.0)), 4),
            "operators": round(float(t.get("operators", 0.0)), 4),
            "network": round(float(t.get("network", 0.0)), 4),
            "write": round(t_write, 4),
        }
        timings.update({k: round(float(t[k]), 4) for k in ("proxy", "transfer") if k in t})
        _say(json.dumps(timings))
    return 0


def _fit_summary(fit: HeadFit) -> str:
    return f"alignment: scale {fit.transform.scale:.6g}, confidence {fit.confidence:.2f}"


def _align_command(args: argparse.Namespace) -> int:
    from .align.alignment import write_alignment
    from .align.head import place_head
    from .errors import OutputError
    from .mesh.meshio import load_mesh

    mesh = load_mesh(args.mesh)
    region = None
    if args.region is not None:
        from .mesh.region import load_region

        region = load_region(args.region, len(mesh.vertices))
    out = Path(args.output)
    if out.is_dir() or not out.parent.is_dir():
        raise OutputError(f"cannot write {out}: " + ("it is a folder" if out.is_dir() else
                          f"the folder {out.parent} does not exist") + "; give a .json file path in an existing folder")
    fit = place_head(mesh.vertices, mesh.triangles, region)  # the placement animate uses (align/head.py)
    try:
        write_alignment(out, fit)
    except OSError as exc:
        raise OutputError(f"cannot write {out}: {exc.strerror or exc}; choose another path") from None
    _say(f"mesh {args.mesh}: {len(mesh.vertices)} vertices; {_fit_summary(fit)}")
    for warning in fit.warnings:
        _say(f"warning: {_one_line(warning)}")
    _say(f"wrote {out}; use it with `animate --align {out}`")
    return 0


def _install_weights(args: argparse.Namespace) -> int:
    from .net.install import install_weights

    dest = install_weights(args.file)
    _say(f"installed {args.file} as {dest}; `animate` now finds it without --checkpoint")
    return 0


def _inspect_checkpoint(args: argparse.Namespace) -> int:
    from .net.checkpoint_report import inspect_checkpoint  # lazy: imports torch

    report = inspect_checkpoint(args.file)
    try:  # a non-ASCII path must not crash a cp1252 console
        sys.stdout.reconfigure(errors="backslashreplace")  # type: ignore[union-attr]
    except (AttributeError, ValueError):
        pass
    print(json.dumps(report.to_json(), indent=1) if args.json else "\n".join(report.lines()), flush=True)
    if not report.usable:
        _say(f"error: {_one_line(report.problem)}")
        return 2
    return 0


# --- the character's own rig (issue 19): `solve`, and `animate --rig` -------------------------------------------

def _add_solve_parser(sub) -> None:
    so = sub.add_parser(
        "solve", help="solve a motion onto a rig's own shape keys (ARKit or any set)",
        description="Find per-frame weights in [0, 1] of RIG's shape keys that reproduce MOTION (the whole clip "
                    "at once: docs/rig-solve.md) and write them by --output's suffix.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=(
            "rigs: .glb/.gltf with morph targets (names from mesh.extras.targetNames) or .npz (neutral, names,\n"
            "      deltas). motions: .npy (frames, vertices, 3) absolute positions or .pc2, on the rig's vertices.\n"
            "outputs (by --output):\n"
            "  *.json  {fps, names, arkit, weights, residual_mm, residual_units, no_effect}\n"
            "  *.csv   Live Link Face: Timecode, BlendShapeCount, 52 ARKit columns, 9 head/eye columns\n"
            "  *.glb   the rig with a weights animation (frame i at i / fps)"
        ),
    )
    so.add_argument("--rig", required=True, metavar="RIG", help="the rig: .glb, .gltf or .npz")
    so.add_argument("--motion", required=True, metavar="MOTION", help="positions per frame: .npy or .pc2")
    so.add_argument("--output", "-o", required=True, metavar="OUT", help=".json, .csv or .glb")
    so.add_argument("--fps", type=float, default=30.0, metavar="F", help="the motion's frame rate (default: 30)")
    _add_rig_options(so)
    so.add_argument("--align", type=_align, default="auto", metavar="{none,blender,auto,T.json}",
                    help="how the rig sits in the network's space, for the residual in mm of that space "
                         "(default: auto = fitted; a rig that is no head gets its residual in its own units only)")


def _add_rig_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--region", metavar="FILE", default=None,
                        help="weigh the fit per vertex: a .npy of vertex indices or weights (default: every vertex)")
    parser.add_argument("--keys", metavar="NAME,NAME,...", default=None,
                        help="solve onto these keys only (default: every key)")
    parser.add_argument("--map", metavar="MAP.json", default=None,
                        help='key name -> ARKit name (or null), overriding what the names say: {"Jaw_Down": "jawOpen"}')
    parser.add_argument("--solve-smoothing", type=float, default=None, metavar="L",
                        help="temporal smoothing of the weights (second differences, unit-free; default 0.6, "
                             "0 = off: the exact fit of every frame; frames the keys reproduce exactly are not "
                             "smoothed; docs/rig-solve.md)")
    parser.add_argument("--solve-symmetry", type=float, default=None, metavar="L",
                        help="tie left/right key pairs together (unit-free; default 0.001)")


def _rig_solve_and_write(args: argparse.Namespace, rig_file, frames, fps: float, mm_per_unit: float | None,
                         region, lively=None) -> str:
    from .solve.exports import write_weights
    from .solve.names import load_mapping
    from .solve.solver import SolveSettings, solve

    keys = [k.strip() for k in args.keys.split(",") if k.strip()] if getattr(args, "keys", None) else None
    mapping = load_mapping(args.map) if getattr(args, "map", None) else None
    chosen = {name: value for name, value in (("smooth_acceleration", getattr(args, "solve_smoothing", None)),
                                              ("symmetry", getattr(args, "solve_symmetry", None))) if value is not None}
    result = solve(rig_file.rig, frames, fps, settings=SolveSettings(**chosen), region=region, keys=keys,
                   mapping=mapping, mm_per_unit=mm_per_unit)
    head_and_eyes = None
    if lively is not None:  # issue 20: blinks and gaze laid over the solved weights, head and eye columns
        live = lively(len(result.weights), fps, result.names, mapping)
        if live is not None:
            import dataclasses

            result = dataclasses.replace(result, weights=live.onto_weights(result.weights, result.names, mapping)
                                         .astype(result.weights.dtype))
            head_and_eyes = live.live_link_columns()
            _say(f"liveliness: {len(live.blink_starts)} blinks, gaze {'on' if live.gaze is not None else 'off'}, "
                 f"head motion {'on' if live.head is not None else 'off'} (seed {args.seed})")
    written, warnings = write_weights(args.output, result, rig_file, head_and_eyes)
    for warning in [*rig_file.warnings, *result.warnings, *warnings]:
        _say(f"warning: {_one_line(warning)}")
    found = sum(a is not None for a in result.match.arkit)
    res = result.residual_mm if result.residual_mm is not None else result.residual
    unit = "mm" if result.residual_mm is not None else "rig units"
    _say(f"solve: {len(result.names)} keys ({found} with ARKit names, {len(result.no_effect)} without effect), "
         f"residual max {res.max:.4g} {unit}, rms {res.rms:.4g} {unit}; "
         f"{sum(result.timings.values()):.2f} s")
    return f"wrote {len(result.weights)} frames of {len(result.names)} weights at {fps:g} fps to {written}"


def _solve_command(args: argparse.Namespace) -> int:
    from .align.head import resolve_placement
    from .errors import AlignmentError
    from .mesh.region import load_region
    from .solve.exports import check_weights_output
    from .solve.rigfile import load_motion, load_rig

    check_weights_output(args.output)
    if not args.fps > 0:
        from .errors import RigError

        raise RigError(f"--fps must be positive, got {args.fps:g}")
    rig_file = load_rig(args.rig)
    frames = load_motion(args.motion)
    region = None if args.region is None else load_region(args.region, len(rig_file.rig.neutral))
    mm_per_unit = None
    if rig_file.triangles is not None and len(rig_file.triangles):
        try:
            transform, _ = resolve_placement(args.align, rig_file.rig.neutral, rig_file.triangles, region)
            mm_per_unit = 1000.0 * float(transform.scale)
        except AlignmentError as exc:
            _say(f"warning: the residual is in the rig's units only: {_one_line(str(exc))}")
    _say(_rig_solve_and_write(args, rig_file, frames, args.fps, mm_per_unit, region))
    return 0


def _animate_rig(args: argparse.Namespace, motion) -> int:
    from .errors import RigError
    from .mesh.region import load_region
    from .paths import find_checkpoint
    from .solve.exports import check_weights_output
    from .solve.rigfile import load_rig

    if args.rig is None or args.mesh is not None:
        raise RigError("give the face as --mesh MESH, or a character's rig as --rig RIG (not both)")
    if args.output is None:
        raise RigError("--rig needs --output: a .json, .csv (Live Link Face) or .glb for the solved weights")
    check_weights_output(args.output)
    rig_file = load_rig(args.rig)
    if rig_file.triangles is None or not len(rig_file.triangles):
        raise RigError(f"the rig {args.rig} has no faces, and the network needs a mesh; give a rig with its faces")
    region = None if args.region is None else load_region(args.region, len(rig_file.rig.neutral))
    checkpoint = find_checkpoint(args.checkpoint)
    # liveliness (issue 20), checked before any compute
    from .live import options as live_options
    from .solve.names import load_mapping

    live_settings = live_options.settings_from(args, rig_output=True)
    if args.jaw_follow is not None:
        raise RigError("--jaw-follow is for vertex outputs: with --rig the rig's own jawOpen moves the teeth")
    live_options.check_rig_keys(live_settings, rig_file.rig.names, load_mapping(args.map) if args.map else None)

    def lively(n_frames, fps, names, mapping):
        from .audio.waveform import load_audio

        return live_options.for_rig(live_settings, names, n_frames, fps, load_audio(str(args.audio)) if
                                    live_settings.anything else None, mapping)

    from .pipeline import animate  # lazy: imports torch

    _say(f"rig {args.rig}: {len(rig_file.rig.neutral)} vertices, {len(rig_file.rig.names)} shape keys; "
         f"checkpoint {checkpoint}")
    anim = animate(rig_file.rig.neutral, rig_file.triangles, str(args.audio), str(checkpoint), style=args.style,
                   align=args.align, progress=_Progress(), use_cache=not args.no_cache, region=region,
                   motion=motion, proxy=args.proxy, inner_shells=not args.keep_inner_shells)
    if anim.left_out:
        _say(f"shells: {anim.left_out} (--keep-inner-shells keeps every part)")
    if anim.alignment is not None:
        _say(_fit_summary(anim.alignment))
    for warning in anim.warnings:
        _say(f"warning: {_one_line(warning)}")
    # the solve reads the network's own region: inner shells it left still are no data for the keys
    solve_region = anim.network_region if anim.network_region is not None else region
    _say(_rig_solve_and_write(args, rig_file, anim.frames, float(anim.fps), 1000.0 * anim.scale, solve_region,
                              lively))
    return 0

# --- end of the rig solve block ----------------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (0 ok, 2 user error, 130 interrupted)."""
    try:  # a non-ASCII path in a message must not crash a cp1252 console
        sys.stderr.reconfigure(errors="backslashreplace")  # type: ignore[union-attr]
    except (AttributeError, ValueError):
        pass
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_usage(sys.stderr)
        _say("error: a command is required: animate, align, solve, batch, install-weights, inspect-checkpoint, "
             "train or evaluate")
        return 2
    try:
        if args.command == "animate":
            return _animate(args)
        if args.command == "align":
            return _align_command(args)
        if args.command == "solve":
            return _solve_command(args)
        if args.command == "inspect-checkpoint":
            return _inspect_checkpoint(args)
        if args.command == "batch":
            from .batch.command import batch

            return batch(args, version())
        if args.command in ("train", "evaluate"):
            from .train.command import run as run_train_command

            return run_train_command(args)
        return _install_weights(args)
    except ScanTalkError as exc:
        _say(f"error: {_one_line(str(exc)) or type(exc).__name__}")
        return 2
    except KeyboardInterrupt:
        _say("error: interrupted; nothing was written")
        return 130
    except Exception as exc:  # MemoryError, or torch's RuntimeError for a failed allocation
        from .errors import OUT_OF_MEMORY_HINT, is_out_of_memory

        if not is_out_of_memory(exc):
            raise  # a bug: keep its traceback
        _say(f"error: out of memory: {OUT_OF_MEMORY_HINT}")
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
