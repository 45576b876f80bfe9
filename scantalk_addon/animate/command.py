"""`python -m scantalk_addon animate`: a mesh (or a character's rig) and speech in, frames (or weights) out.

The pipeline's own command: the mesh is read and checked, the output path, the region and the liveliness
options are checked before any compute, the network runs through `pipeline.animate`, the frames are written
as they come (.npy/.pc2) or factored (.glb/.npz); with --rig the motion is solved onto the rig's keys
(solve/command.py); with `--mesh MESH --rig auto` the ARKit keys are made for the mesh first, in memory
(autorig/command.py), and the motion is solved onto them. Only argparse at module level, so `--help` stays instant; torch loads when it runs.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from pathlib import Path

from ..console import options
from ..console.output import StageProgress, fit_summary, one_line, say
from ..solve.command import solve_and_write


def add_command(sub: argparse._SubParsersAction) -> None:
    """Register `animate` on the CLI's subparsers."""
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
    an.add_argument("--mesh", metavar="MESH", help="neutral face mesh (.ply, .obj, .off); not with --rig RIG "
                    "(but with --rig auto)")
    an.add_argument("--rig", metavar="RIG", default=None,
                    help="animate a character's own rig (.glb/.gltf with morph targets, or .npz) and solve the "
                         "motion onto its shape keys; --output is then .json, .csv (Live Link Face) or .glb "
                         "(see `solve`); 'auto' with --mesh: make the mesh's ARKit keys first (as `rig` does), "
                         "then solve onto them, so --blinks and --gaze work on a raw scan")
    an.add_argument("--keys", metavar="NAME,NAME,...", default=None, help="with --rig: solve onto these keys only")
    an.add_argument("--map", metavar="MAP.json", default=None, help="with --rig: key name -> ARKit name (see `solve`)")
    an.add_argument("--solve-smoothing", type=float, default=None, metavar="L", help="with --rig: see `solve`")
    an.add_argument("--solve-symmetry", type=float, default=None, metavar="L", help="with --rig: see `solve`")
    an.add_argument("--audio", required=True, metavar="AUDIO", help="speech audio: .wav, or .flac/.ogg/.mp3 when the optional soundfile package is installed "
                    "(pip install soundfile)")
    an.add_argument("--checkpoint", metavar="CKPT", default=None,
                    help="ScanTalk checkpoint (.pth.tar); default: $SCANTALK_CHECKPOINT or the installed weights")
    an.add_argument("--style", type=options.style, default="vocaset", metavar="{vocaset,multiface,biwi}",
                    help="speaking style (dataset) to imitate, case-insensitive; BIWI gives 25 fps, the others 30 fps "
                         "(default: vocaset)")
    an.add_argument("--align", type=options.align, default=None, metavar="{none,blender,auto,T.json}",
                    help="space of the mesh: 'none' = already the network's (metres, Y up, facing +Z); "
                         "'blender' = Blender's Z up, facing -Y; 'auto' = estimate scale, rotation and position "
                         "from the head's shape (see `align`); T.json = a matrix written by `align` or by hand "
                         "(default: none; auto with --rig auto)")
    an.add_argument("--region", metavar="FILE", default=None,
                    help="animate only part of the mesh: a .npy of vertex indices (int) or per-vertex weights "
                         "in [0, 1] (float, one per vertex); other vertices stay still, weights below 1 scale "
                         "the motion (e.g. the head of a full character, with a falloff at the neck)")
    an.add_argument("--strength", type=options.strength, default=1.0, metavar="S",
                    help="scale the whole motion, 0..2 (default: 1)")
    an.add_argument("--proxy", type=options.proxy, default="auto", metavar="{auto,off,N}",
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
    from ..live.options import add_arguments as add_liveliness_arguments  # issue 20: argparse only

    add_liveliness_arguments(an)


def run(args: argparse.Namespace) -> int:
    from ..align.alignment import FIXED_MODES, space_warnings
    from ..formats.compact_files import write_compact
    from ..motion.compact import check_settings
    from ..formats.frames import COMPACT_SUFFIXES, check_output_path, is_directory_output, stream_output, write_output
    from ..mesh.meshio import load_mesh
    from ..motion.controls import MotionControls
    from ..paths import find_checkpoint

    motion = MotionControls(strength=args.strength, smoothing=args.smoothing, offset=args.offset,
                            blend_frames=args.blend_frames)
    max_error, max_keys = check_settings(args.max_error_mm * 1e-3, args.max_keys)
    if args.align is None:  # the made rig needs the head placed; a given mesh keeps the historic default
        args.align = "auto" if args.rig == "auto" else "none"
    if args.rig is not None or args.mesh is None:
        return _animate_rig(args, motion)

    t0 = time.perf_counter()
    mesh = load_mesh(args.mesh)
    region = None
    if args.region is not None:
        from ..mesh.region import load_region

        region = load_region(args.region, len(mesh.vertices))
    t_mesh = time.perf_counter() - t0
    checkpoint = find_checkpoint(args.checkpoint)
    output = args.output
    if output is None:
        output = f"{Path(args.mesh).stem}_{Path(args.audio).stem}.npy"
    check_output_path(output)  # fail before minutes of compute, not after
    # liveliness (issue 20), checked before any compute: blinks, gaze, head motion need a rig output
    from ..live import options as live_options

    live_options.settings_from(args, rig_output=getattr(args, "rig", None) is not None)
    followed = None if args.jaw_follow is None else live_options.load_followed(args.jaw_follow, len(mesh.vertices))
    audio = Path(args.audio)
    if not audio.is_file():
        from ..errors import AudioError

        raise AudioError(f"audio file not found: {audio}; check the path" if not audio.exists()
                         else f"audio path is not a file: {audio}; give an audio file")

    from ..pipeline import animate  # lazy: imports torch

    say(f"mesh {args.mesh}: {len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles; "
         f"checkpoint {checkpoint}")
    head = mesh.vertices if region is None else mesh.vertices[region > 0]  # a body under the head is not the head
    if args.align in FIXED_MODES:
        for warning in space_warnings(head, args.align):
            say(f"warning: {warning}")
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
            progress=StageProgress(),
            use_cache=not args.no_cache,
            region=region,
            motion=motion,
            proxy=args.proxy,
            sink=stream,
            inner_shells=not args.keep_inner_shells,
        )
        if anim.left_out:
            say(f"shells: {anim.left_out} (--keep-inner-shells keeps every part)")
        if followed is not None:
            anim.frames = live_options.jaw_followed(anim.frames, mesh.vertices, followed, anim.transform)
            say(f"jaw follow: {len(followed)} vertices follow the jaw fitted from the chin")
        if anim.proxy_vertices is not None:
            say(f"proxy: the network ran on {anim.proxy_vertices} vertices; their motion was carried to all "
                 f"{len(mesh.vertices)} (--proxy off for the whole mesh)")
        if anim.alignment is not None:
            say(fit_summary(anim.alignment))
        for warning in anim.warnings:
            say(f"warning: {one_line(warning)}")
        t1 = time.perf_counter()
        if not is_directory_output(output) and Path(output).suffix.lower() in COMPACT_SUFFIXES:
            import warnings

            with warnings.catch_warnings(record=True) as caught:  # the key-cap warning, as one `warning:` line
                warnings.simplefilter("always", UserWarning)
                written, result = write_compact(output, anim.frames, mesh.vertices, mesh.triangles, anim.fps,
                                                max_error=max_error, max_k=max_keys, scale=anim.scale)
            for w in caught:
                say(f"warning: {one_line(str(w.message))}")
            say(f"compact: {result.k} keys{' + offset' if result.has_offset else ''}, "
                 f"max error {result.max_error_m * 1e3:.3f} mm "
                 f"(target {max_error * 1e3:g} mm), rms {result.rms_error * anim.scale * 1e3:.4f} mm")
        elif stream is not None:
            written = stream.commit()
        else:
            written = write_output(output, anim.frames, mesh.triangles)
        t_write = time.perf_counter() - t1
    n_frames = anim.n_frames
    say(f"wrote {n_frames} frames at {anim.fps} fps ({n_frames / anim.fps:.2f} s, style {args.style}) to {written}")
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
        say(json.dumps(timings))
    return 0


def _animate_rig(args: argparse.Namespace, motion) -> int:
    from ..errors import RigError
    from ..mesh.region import load_region
    from ..paths import find_checkpoint
    from ..solve.exports import check_weights_output
    from ..solve.rigfile import load_rig

    auto = args.rig == "auto"
    if auto and args.mesh is None:
        raise RigError("--rig auto makes the ARKit keys for a mesh: give it as --mesh MESH")
    if args.rig is None or (args.mesh is not None and not auto):
        raise RigError("give the face as --mesh MESH, or a character's rig as --rig RIG (not both; "
                       "--mesh MESH --rig auto makes the mesh's keys first)")
    if args.output is None:
        raise RigError("--rig needs --output: a .json, .csv (Live Link Face) or .glb for the solved weights")
    check_weights_output(args.output)
    if auto:
        from ..mesh.meshio import load_mesh

        mesh = load_mesh(args.mesh)
        region = None if args.region is None else load_region(args.region, len(mesh.vertices))
    else:
        rig_file = load_rig(args.rig)
        if rig_file.triangles is None or not len(rig_file.triangles):
            raise RigError(f"the rig {args.rig} has no faces, and the network needs a mesh; give a rig with its faces")
        region = None if args.region is None else load_region(args.region, len(rig_file.rig.neutral))
    checkpoint = find_checkpoint(args.checkpoint)
    # liveliness (issue 20), checked before any compute
    from ..live import options as live_options
    from ..solve.names import load_mapping

    live_settings = live_options.settings_from(args, rig_output=True)
    if args.jaw_follow is not None:
        raise RigError("--jaw-follow is for vertex outputs: with --rig the rig's own jawOpen moves the teeth")
    align = args.align
    if auto:  # everything is checked: now make the keys (the head fit's refusal, or the region's, comes here)
        if not Path(args.audio).is_file():
            from ..errors import AudioError

            raise AudioError(f"audio file not found: {args.audio}; check the path" if not Path(args.audio).exists()
                             else f"audio path is not a file: {args.audio}; give an audio file")
        rig_file, align = _made_rig_file(args, mesh, region)
    live_options.check_rig_keys(live_settings, rig_file.rig.names, load_mapping(args.map) if args.map else None)

    def lively(n_frames, fps, names, mapping):
        from ..audio.waveform import load_audio

        return live_options.for_rig(live_settings, names, n_frames, fps, load_audio(str(args.audio)) if
                                    live_settings.anything else None, mapping)

    from ..pipeline import animate  # lazy: imports torch

    say(f"rig {args.rig}: {len(rig_file.rig.neutral)} vertices, {len(rig_file.rig.names)} shape keys; "
         f"checkpoint {checkpoint}")
    anim = animate(rig_file.rig.neutral, rig_file.triangles, str(args.audio), str(checkpoint), style=args.style,
                   align=align, progress=StageProgress(), use_cache=not args.no_cache, region=region,
                   motion=motion, proxy=args.proxy, inner_shells=not args.keep_inner_shells)
    if anim.left_out:
        say(f"shells: {anim.left_out} (--keep-inner-shells keeps every part)")
    if anim.alignment is not None:
        say(fit_summary(anim.alignment))
    for warning in anim.warnings:
        say(f"warning: {one_line(warning)}")
    # the solve reads the network's own region: inner shells it left still are no data for the keys
    solve_region = anim.network_region if anim.network_region is not None else region
    say(solve_and_write(args, rig_file, anim.frames, float(anim.fps), 1000.0 * anim.scale, solve_region,
                              lively, None if anim.transform is None else anim.transform.matrix))
    return 0


def _made_rig_file(args: argparse.Namespace, mesh, region):
    """`--rig auto`: the mesh's ARKit keys made in memory, as a RigFile, and the alignment the network then uses
    (the rig's own head fit, so the keys and the motion share one placement)."""
    from ..align.alignment import Similarity
    from ..autorig.command import make_and_say
    from ..solve.rigfile import RigFile
    from ..solve.solver import Rig

    made = make_and_say(mesh.vertices, mesh.triangles, args.align, region)
    rig = Rig.from_arrays(made.neutral, made.deltas, list(made.names))
    placement = made.report.get("placement")
    align = Similarity.from_matrix(placement["matrix"]) if placement is not None else args.align
    return RigFile(rig, mesh.triangles, Path(args.mesh), warnings=[]), align
