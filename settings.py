# SPDX-License-Identifier: GPL-3.0-or-later
"""Settings: add-on preferences (user-wide), per-object settings, transient job state.

The one module of setting and property definitions that both operators/ and ui/ read (it imports
neither), so data flows one way: settings -> operators -> ui.

* `ScanTalkPreferences` (AddonPreferences): checkpoint, CPU threads, default output, Engine Python,
  how long the engine stays loaded between runs.
* `Object.scantalk` (ScanTalkObjectSettings): the artist's choices for that character, plus the
  bookkeeping of the ScanTalk result on it (what to replace on re-run and remove on Clear).
* `WindowManager.scantalk_job` (ScanTalkJobState): progress of the running job; not saved.
"""

from __future__ import annotations

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty, IntVectorProperty, PointerProperty,
                       StringProperty)

from . import compat
from .scantalk_addon.live.mood_timeline import TRANSITION_DEFAULT_S, TRANSITION_RANGE
from .scantalk_addon.live.moods import INTENSITY_RANGE, MOOD_NAMES, PRESETS
from .scantalk_addon.worker import enginepy, jobs
from .scantalk_addon.motion.compact import DEFAULT_MAX_K, MAX_K_LIMIT
from .scantalk_addon.motion.controls import BLEND_MAX, OFFSET_MAX, SMOOTHING_MAX
from .scantalk_addon.paths import OFFICIAL_CHECKPOINT_NAMES, WEIGHTS_URL

#: The extension's module name, e.g. "bl_ext.user_default.scantalk".
ADDON_ID = __package__

STYLE_ITEMS = [
    ("VOCASET", "VOCASET", "Speaking style learnt on VOCASET (30 fps)"),
    ("MULTIFACE", "Multiface", "Speaking style learnt on Multiface (30 fps)"),
    ("BIWI", "BIWI", "Speaking style learnt on BIWI (25 fps)"),
]
#: The order is the stored enum values of saved files: append new items, never reorder.
OUTPUT_ITEMS = [
    ("COMPACT_KEYS", "Compact Shape Keys", "The network's per-vertex motion as a few basis shape keys "
     "(ScanTalk_B00, ...) with keyed weights that reproduce every vertex at every frame within 0.2 mm; plays in "
     "real time, exports to glTF/FBX as morph targets"),
    ("SHAPE_KEYS", "Shape Keys", "The network's exact per-vertex motion, one relative shape key per output frame, "
     "values keyed: exact at every frame, but slow to play above a few hundred frames"),
    ("MESH_CACHE", "Mesh Cache", "The network's exact per-vertex motion in a PC2 file next to the .blend, read by a "
     "Mesh Cache modifier; small .blend, fast playback"),
    ("RIG", "Character's Shape Keys", "The default: the motion solved onto the object's own ARKit shape keys (or "
     "any set), made first when it has none, so blinks and gaze work on a raw scan; weights keyed in ScanTalk's "
     "own action on its own NLA track, the artist's keys and drivers stay. Not the exact per-vertex motion: "
     "what the keys can express (Keep Residual adds the rest)"),
]
#: Issue 25: every head gets a rig, so the default is ARKit weights on the character's own keys (made first
#: where it has none); Compact Shape Keys (within 0.2 mm), Shape Keys and Mesh Cache are the exact per-vertex outputs.
OUTPUT_DEFAULT = "RIG"
OUTPUT_LABELS = {identifier: name for identifier, name, _d in OUTPUT_ITEMS}
#: Above this many output frames the panel recommends Compact Shape Keys or Mesh Cache over Shape Keys.
SHAPE_KEYS_FRAME_LIMIT = 600
OBJECT_OUTPUT_ITEMS = [("DEFAULT", "Default", "Use the default output from the add-on preferences "
                        "(Character's Shape Keys unless changed)")] + OUTPUT_ITEMS
ALIGN_ITEMS = [
    ("AUTO", "Auto", "Find the head and fit it into the network's space (any units, up axis, facing, position); "
     "refused when the mesh does not look like a head. Show Alignment shows the fit"),
    ("NONE", "None", "The object's local coordinates are already in the network's space (Y up, +Z forward, metres)"),
    ("BLENDER", "Blender", "Local coordinates are Blender's Z up, -Y forward, metres; mapped to the network's space and back"),
    ("EMPTY", "Empty", "An Empty marks the network's space: its axes and unit size are the network's metres, "
     "Y up, +Z forward (place it by hand, or start from Show Alignment)"),
]
ALIGN_DEFAULT = "AUTO"
#: Range of the strength setting (scantalk_addon.mesh.region.STRENGTH_RANGE).
STRENGTH_MIN, STRENGTH_MAX = 0.0, 2.0
#: Default of the proxy setting (scantalk_addon.mesh.proxy.AUTO_THRESHOLD, the CLI's `--proxy auto`).
PROXY_DEFAULT = 30_000
PROXY_DESCRIPTION = ("High-resolution meshes: above this many animated vertices the network runs on a proxy of at "
                     "most 10,000 vertices and its motion is carried to every vertex (0 = off: always the whole mesh)")
#: Motion controls (scantalk_addon.motion.controls): the defaults reproduce the network output exactly.
MOTION_PROPERTIES = ("smoothing", "offset", "blend_frames")
SMOOTHING_DESCRIPTION = "Temporal smoothing: width (FWHM) of a zero-phase Gaussian filter in output frames; 0 = off"
OFFSET_DESCRIPTION = ("Shift the animation against the sound, in output frames; negative = the mouth moves earlier "
                      "(lip sync is usually judged best a frame or two early)")
BLEND_DESCRIPTION = "Ease in from and out to the rest pose over this many output frames at both ends; 0 = off"

PREVIEW_ENGINE_ITEMS = [
    ("WORKBENCH", "Workbench", "Solid shading: fast, needs no lights"),
    ("EEVEE", "EEVEE", "The scene's materials and lights (slower)"),
]
PREVIEW_CAMERA_NAME = "ScanTalk Preview Camera"

# --- liveliness (issue 20): blinks, gaze, head motion, jaw follow ---
LIVELINESS_PROPERTIES = ("blinks", "blink_interval", "gaze", "gaze_eye_left", "gaze_eye_right", "gaze_armature",
                         "gaze_bone_left", "gaze_bone_right", "head_motion", "head_armature", "head_bone",
                         "jaw_follow", "jaw_follow_group", "liveliness_seed",
                         "brows", "brow_strength", "nods", "nod_strength")  # issue 26: prosody
JAW_FOLLOW_ITEMS = [
    ("NONE", "None", "Teeth and tongue move as the rest of the result (or stay, when left out as inner shells)"),
    ("GROUP", "Vertex Group", "The vertex group (lower teeth, tongue) follows the jaw fitted from the chin, rigidly"),
]
BLINK_INTERVAL_DEFAULT = 3.5  # seconds (scantalk_addon.live.blinks.BlinkSettings)
BLINKS_DESCRIPTION = ("Blink on the object's own eyeBlink keys (found by name), seeded, placed in the speech pauses; "
                      "keyed in ScanTalk's own NLA track")
GAZE_DESCRIPTION = "Small eye saccades on the object's own eyeLook keys, mostly looking ahead"
HEAD_MOTION_DESCRIPTION = ("Turn the head a few degrees with the voice (the object's delta rotation, about the top "
                           "of the neck; at rest in silence)")
SEED_DESCRIPTION = "Seed of the blinks, gaze, head motion, brows and nods: the same seed gives the same curves"
# --- prosody (issue 26): brow raises and nods on the voice's pitch accents ---
BROWS_DESCRIPTION = ("Raise the brows (the object's own browInnerUp and browOuterUp keys) just before some of the "
                     "voice's pitch accents, higher on the larger ones; keyed in ScanTalk's own NLA track")
BROW_STRENGTH_DESCRIPTION = "Height of the brow raises: 0 none, 1 the default, 2 twice as high"
NODS_DESCRIPTION = ("Small head nods on the voice's pitch accents, added to the head motion's pitch "
                    "(needs Head Motion)")
NOD_STRENGTH_DESCRIPTION = "Depth of the nods: 0 none, 1 the default (about 1.5 degrees), 2 twice as deep"
HEAD_BONE_DESCRIPTION = ("Turn this armature's bone (its rotation, blend Add on ScanTalk's track) instead of the "
                         "object's delta rotation; empty: the object")
EYE_BONE_DESCRIPTION = "Eye bones of this armature the gaze turns (their rotation, blend Add); empty: none"
EYE_DESCRIPTION = ("An eye object the gaze turns (its delta rotation, about its own origin: put it at the eye's "
                   "centre); empty: the eyeLook keys only")

# --- moods (issue 26): a mood on the object's own ARKit keys, its keyable intensity, timed changes ---
MOOD_ITEMS = [(n.upper(), n.capitalize(), f"{n.capitalize()}: {PRESETS[n].source}") for n in MOOD_NAMES]
MOOD_DESCRIPTION = ("The character's mood from the start frame, on its own ARKit keys (brows, lids, cheeks at full "
                    "strength; the mouth only in the speech pauses); keyed in ScanTalk's Liveliness NLA track")
MOOD_INTENSITY_DESCRIPTION = ("How strong the mood is (1 = the preset as written, up to 1.5); key it to change "
                              "it over time: the run reads it at every frame")
MOOD_TRANSITION_DESCRIPTION = ("Seconds a change of mood takes (longer where a change is too large for it, so no "
                               "weight jumps)")


class ScanTalkTimedMood(bpy.types.PropertyGroup):
    """One change of mood: from `frame` on, `mood` at `intensity` (reached after the transition)."""

    frame: IntProperty(name="Frame", description="The scene frame the change of mood starts at", default=1)
    mood: EnumProperty(name="Mood", items=MOOD_ITEMS, default="NEUTRAL")
    intensity: FloatProperty(name="Intensity", default=1.0, min=INTENSITY_RANGE[0], max=INTENSITY_RANGE[1])


_PATH_OPTIONS = compat.PATH_OPTIONS  # `//`-relative paths, where the running Blender knows the option

AUDIO_SOURCE_ITEMS = [
    ("FILE", "File", "An audio file: WAV, or any format Blender plays (MP3, FLAC, OGG, Opus, AAC/M4A, a video's sound)"),
    ("STRIP", "Sound Strip", "A sound strip already in the Sequencer: its sound between its handles, starting the "
     "animation at its first visible frame"),
]


def sound_strip_names(_self, context: bpy.types.Context, edit_text: str) -> list[str]:
    """Search list of the Sound Strip field: the scene's sound strips."""
    se = context.scene.sequence_editor if context.scene is not None else None
    if se is None:
        return []
    names = sorted(st.name for st in compat.strips_all(se) if st.type == "SOUND")
    return [n for n in names if edit_text.lower() in n.lower()]


#: Default and range of "Keep Engine Loaded" (minutes; jobs.WARM_IDLE_TIMEOUT_S is the engine's default).
KEEP_LOADED_DEFAULT_MIN, KEEP_LOADED_MAX_MIN = jobs.WARM_IDLE_TIMEOUT_S / 60.0, 24 * 60.0


def _engine_changed(_self, _context: bpy.types.Context) -> None:
    # A warm worker of the old interpreter would never be used again: free its memory now.
    jobs.stop_idle_warm(0.0)


def _keep_loaded_changed(self, _context: bpy.types.Context) -> None:
    jobs.stop_idle_warm(keep_loaded_seconds(self))


def keep_loaded_seconds(prefs: "ScanTalkPreferences | None") -> float:
    """Seconds the warm worker waits for the next job (0: a fresh worker per run)."""
    minutes = prefs.keep_engine_loaded if prefs is not None else KEEP_LOADED_DEFAULT_MIN
    return max(0.0, float(minutes)) * 60.0


class ScanTalkPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_ID

    checkpoint_path: StringProperty(
        name="Checkpoint",
        description="The official ScanTalk checkpoint (.pth.tar) used when the operator gets none",
        subtype="FILE_PATH",
    )
    threads: IntProperty(
        name="CPU Threads",
        description="Threads for the network (0 = all cores but one in the UI, all cores in background)",
        default=0,
        min=0,
        max=256,
    )
    default_output: EnumProperty(name="Default Output", description="The output of an object whose Output is "
                                 "Default: Character's Shape Keys (ARKit weights, the keys made first where there "
                                 "are none), or one of the exact per-vertex outputs", items=OUTPUT_ITEMS,
                                 default=OUTPUT_DEFAULT)
    compact_max_k: IntProperty(
        name="Max Compact Keys",
        description="Compact Shape Keys: the most basis keys a result may use (fewer when fewer reach 0.2 mm)",
        default=DEFAULT_MAX_K,
        min=1,
        max=MAX_K_LIMIT,
    )
    engine_python: StringProperty(
        name="Engine Python",
        description="Python that runs the network, with torch, numpy and scipy (a studio's managed environment). "
                    "Empty: $SCANTALK_ENGINE_PYTHON, else Blender's own Python with the extension's wheels",
        subtype="FILE_PATH",
        update=_engine_changed,
    )
    keep_engine_loaded: FloatProperty(
        name="Keep Engine Loaded",
        description="Minutes the engine process stays loaded after a run (torch, the checkpoint and the last "
                    "meshes' operators in memory), so the next Animate skips its start-up; showing the ScanTalk "
                    "tab starts it ahead of the first click. It uses memory meanwhile. 0: a fresh process for "
                    "every run",
        default=KEEP_LOADED_DEFAULT_MIN,
        min=0.0,
        max=KEEP_LOADED_MAX_MIN,
        soft_max=120.0,
        precision=1,
        update=_keep_loaded_changed,
    )

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        row = layout.row(align=True)
        row.prop(self, "checkpoint_path")
        row.operator("scantalk.check_checkpoint", text="Check", icon="VIEWZOOM")
        col = layout.column(align=True)
        col.label(text="Official weights (CC BY-NC 4.0): the authors' Google Drive, linked from", icon="INFO")
        col.label(text=f"{WEIGHTS_URL}  -  file {OFFICIAL_CHECKPOINT_NAMES[0]}")
        layout.prop(self, "threads")
        layout.prop(self, "default_output")
        layout.prop(self, "compact_max_k")
        layout.prop(self, "engine_python")
        layout.prop(self, "keep_engine_loaded")
        problem = enginepy.quick_problem(bpy.path.abspath(self.engine_python))
        where = enginepy.configured(bpy.path.abspath(self.engine_python))
        if problem:
            layout.label(text=problem, icon="ERROR")
        elif where is not None and not self.engine_python:
            layout.label(text=f"From ${enginepy.ENV}: {where[0]}", icon="INFO")


class ScanTalkObjectSettings(bpy.types.PropertyGroup):
    audio_source: EnumProperty(name="Audio From", items=AUDIO_SOURCE_ITEMS, default="FILE")
    audio_path: StringProperty(name="Audio", description="Speech to animate from (WAV; other formats where Blender "
                               "can decode them)", subtype="FILE_PATH", options=_PATH_OPTIONS)
    sound_strip: StringProperty(name="Sound Strip", description="The sound strip to animate from (empty: the one "
                                "under the playhead, else the first)", search=sound_strip_names)
    style: EnumProperty(name="Style", items=STYLE_ITEMS, default="VOCASET")
    output: EnumProperty(name="Output", items=OBJECT_OUTPUT_ITEMS, default="DEFAULT")
    align: EnumProperty(name="Alignment", items=ALIGN_ITEMS, default=ALIGN_DEFAULT)
    align_empty: StringProperty(name="Align Empty", description="Name of the Empty that marks the network's space "
                                "(Alignment: Empty)")
    vertex_group: StringProperty(name="Vertex Group", description="Animate only this vertex group (e.g. the head of "
                                 "a full character); weights below 1 scale the motion; empty: the whole mesh")
    strength: FloatProperty(name="Strength", description="Scales the whole motion (1 = the network's own)",
                            default=1.0, min=STRENGTH_MIN, max=STRENGTH_MAX, soft_min=STRENGTH_MIN, soft_max=STRENGTH_MAX)
    proxy_vertices: IntProperty(name="Proxy Above", description=PROXY_DESCRIPTION, default=PROXY_DEFAULT, min=0)
    smoothing: FloatProperty(name="Smoothing", description=SMOOTHING_DESCRIPTION, default=0.0, min=0.0,
                             max=SMOOTHING_MAX, soft_max=6.0, step=50)
    offset: IntProperty(name="Offset", description=OFFSET_DESCRIPTION, default=0, min=-OFFSET_MAX, max=OFFSET_MAX,
                        soft_min=-10, soft_max=10)
    blend_frames: IntProperty(name="Blend Frames", description=BLEND_DESCRIPTION, default=0, min=0, max=BLEND_MAX,
                              soft_max=30)
    use_scene_start: BoolProperty(name="Use Scene Start", description="Start at the scene's first frame",
                                  default=True)
    frame_start: IntProperty(name="Frame Start", description="Scene frame of the first output frame", default=1)
    add_sound_strip: BoolProperty(name="Add Sound Strip", description="Add the audio to the Sequencer at the start frame",
                                  default=True)

    # --- Output: Character's Shape Keys (issue 19) ---
    rig_keys: StringProperty(name="Solve Keys", description="Comma-separated names of the shape keys to solve onto "
                             "(empty: every relative key but the Basis and ScanTalk's own)")
    rig_mapping: StringProperty(name="Key Mapping", description='JSON {"key name": "ARKit name" or null}: overrides '
                                "or completes what the key names say (for the Live Link / ARKit names)")
    rig_smoothing: FloatProperty(name="Solve Smoothing", description="Temporal smoothing of the solved weights "
                                 "(second differences, unit-free); 0 = the exact fit of every frame", default=0.6,
                                 min=0.0, soft_max=5.0)
    rig_symmetry: FloatProperty(name="Solve Symmetry", description="How strongly left/right key pairs move together "
                                "(unit-free); 0 = independent", default=0.001, min=0.0, soft_max=1.0, precision=4)
    keep_residual: BoolProperty(name="Keep Residual", description="Also add what the rig cannot express as Compact "
                                "corrective keys (ScanTalk_B00, ...), so nothing of the network's motion is lost",
                                default=False)
    result_rig: StringProperty(name="Rig Result", description="JSON summary of the last solve onto the object's "
                               "keys: keys, ARKit names found, keys without effect, residual (mm and object units)")

    # --- the ScanTalk result on this object (written by the operators, read by Clear/re-run) ---
    result_output: StringProperty(name="Result Output", description="'COMPACT_KEYS', 'SHAPE_KEYS', 'MESH_CACHE', "
                                  "'RIG' or empty")
    result_key_count: IntProperty(name="Result Keys")
    result_created_basis: BoolProperty(name="Result Created Basis")
    result_action: StringProperty(name="Result Action", description="Action that holds ScanTalk's F-curves")
    result_action_owned: BoolProperty(name="Result Action Owned", description="ScanTalk created that action")
    result_cache_path: StringProperty(name="Result Cache", subtype="FILE_PATH", options=_PATH_OPTIONS)
    result_vertex_count: IntProperty(name="Result Vertex Count")
    result_strip: StringProperty(name="Result Strip", description="Name of ScanTalk's sound strip")
    result_strip_scene: StringProperty(name="Result Strip Scene")
    result_compact_k: IntProperty(name="Compact Keys", description="Basis shape keys of the Compact Shape Keys result")
    result_compact_max_error: FloatProperty(name="Max Error", description="Largest distance of any vertex at any "
                                            "output frame from the engine's output (object units)", precision=6)
    result_compact_rms_error: FloatProperty(name="RMS Error", description="RMS of that distance (object units)",
                                            precision=6)
    result_compact_max_error_m: FloatProperty(name="Max Error (m)", description="The max error in the network's "
                                              "metres (the 0.2 mm target)", precision=7)
    result_compact_capped: BoolProperty(name="Capped", description="The key cap was reached before the 0.2 mm target")

    # --- summary of the last run, for the panel ---
    last_frames: IntProperty(name="Frames")
    last_fps: IntProperty(name="Model FPS")
    last_seconds: FloatProperty(name="Seconds")
    last_frame_start: IntProperty(name="First Frame")
    last_frame_end: IntProperty(name="Last Frame")
    last_engine_s: FloatProperty(name="Engine Seconds")
    last_worker_s: FloatProperty(name="Worker Seconds", description="Worker process lifetime: start-up, imports, engine")
    last_write_s: FloatProperty(name="Blender Write Seconds")
    last_total_s: FloatProperty(name="Total Seconds")
    last_timings: StringProperty(name="Timings", description="JSON: the worker's seconds per stage")
    last_alignment: StringProperty(name="Alignment", description="JSON: the Auto fit of the last run "
                                   "(matrix, scale, confidence, warnings), empty for the other modes")
    lip_line: StringProperty(name="Lip Line", description="JSON list of the vertices of the closed lips found by the "
                             "last run (the network cannot open a closed mouth), empty when the mouth has an opening")
    last_network_matrix: StringProperty(name="Network Matrix", description="JSON 4x4: the object's local "
                                        "coordinates -> the network's space in the last run (frames the preview camera)")
    last_vertex_group: StringProperty(name="Last Vertex Group", description="The vertex group the last run animated")

    # --- preview movie ---
    preview_filepath: StringProperty(name="Preview Movie", description="MP4 file the preview is rendered to (empty: "
                                     "//scantalk/<object>_preview.mp4 next to the .blend)", subtype="FILE_PATH",
                                     options=_PATH_OPTIONS)
    preview_resolution: IntVectorProperty(name="Resolution", description="Width and height of the preview in pixels",
                                          size=2, default=(640, 480), min=16, max=8192)
    preview_engine: EnumProperty(name="Render Engine", items=PREVIEW_ENGINE_ITEMS, default="WORKBENCH")
    alignment_empty: StringProperty(name="Alignment Empty", description="The Empty that Show Alignment made "
                                    "(updated, not duplicated, on the next Show Alignment)")

    # --- liveliness (issue 20); blinks and gaze act only where the keys exist (the panel says so) ---
    show_liveliness: BoolProperty(name="Liveliness", description="Show the liveliness settings", default=False)
    blinks: BoolProperty(name="Blinks", description=BLINKS_DESCRIPTION, default=True)
    blink_interval: FloatProperty(name="Blink Interval", description="Mean seconds between blinks",
                                  default=BLINK_INTERVAL_DEFAULT, min=1.2, max=20.0, unit="TIME_ABSOLUTE")
    gaze: BoolProperty(name="Gaze", description=GAZE_DESCRIPTION, default=True)
    gaze_eye_left: StringProperty(name="Left Eye", description=EYE_DESCRIPTION)
    gaze_eye_right: StringProperty(name="Right Eye", description=EYE_DESCRIPTION)
    gaze_armature: StringProperty(name="Eye Armature", description=EYE_BONE_DESCRIPTION)
    gaze_bone_left: StringProperty(name="Left Eye Bone", description=EYE_BONE_DESCRIPTION)
    gaze_bone_right: StringProperty(name="Right Eye Bone", description=EYE_BONE_DESCRIPTION)
    head_motion: BoolProperty(name="Head Motion", description=HEAD_MOTION_DESCRIPTION, default=False)
    head_armature: StringProperty(name="Head Armature", description=HEAD_BONE_DESCRIPTION)
    head_bone: StringProperty(name="Head Bone", description=HEAD_BONE_DESCRIPTION)
    jaw_follow: EnumProperty(name="Jaw Follow", items=JAW_FOLLOW_ITEMS, default="NONE")
    jaw_follow_group: StringProperty(name="Jaw Group", description="Vertex group that follows the jaw "
                                     "(lower teeth, tongue)")
    liveliness_seed: IntProperty(name="Seed", description=SEED_DESCRIPTION, default=0, min=0)
    # --- moods (issue 26) ---
    show_mood: BoolProperty(name="Mood", description="Show the mood settings", default=False)
    mood: EnumProperty(name="Mood", description=MOOD_DESCRIPTION, items=MOOD_ITEMS, default="NEUTRAL")
    mood_intensity: FloatProperty(name="Intensity", description=MOOD_INTENSITY_DESCRIPTION, default=1.0,
                                  min=INTENSITY_RANGE[0], max=INTENSITY_RANGE[1])
    mood_transition: FloatProperty(name="Transition", description=MOOD_TRANSITION_DESCRIPTION,
                                   default=TRANSITION_DEFAULT_S, min=TRANSITION_RANGE[0], max=TRANSITION_RANGE[1],
                                   unit="TIME_ABSOLUTE")
    timed_moods: CollectionProperty(type=ScanTalkTimedMood, name="Timed Moods")
    timed_moods_index: IntProperty(name="Timed Mood", default=0, min=0)
    # --- prosody (issue 26): off by default (a re-run of an older scene keys what it keyed before) ---
    brows: BoolProperty(name="Brows", description=BROWS_DESCRIPTION, default=False)
    brow_strength: FloatProperty(name="Brow Strength", description=BROW_STRENGTH_DESCRIPTION, default=1.0,
                                 min=0.0, max=2.0)
    nods: BoolProperty(name="Nods", description=NODS_DESCRIPTION, default=False)
    nod_strength: FloatProperty(name="Nod Strength", description=NOD_STRENGTH_DESCRIPTION, default=1.0,
                                min=0.0, max=2.0)
    last_left_out: StringProperty(name="Left Out", description="The inner shells the last run left out of the "
                                  "fit and the network")

    # --- Make ARKit Keys (issue 25): the keys made for this object, read by the panel ---
    made_keys: StringProperty(name="Made Keys", description="JSON summary of the ARKit keys ScanTalk made for this "
                              "object (names, keys not made and why, warnings, seconds); the keys themselves are "
                              "the object's own")


class ScanTalkJobState(bpy.types.PropertyGroup):
    running: BoolProperty(name="Running")
    object_name: StringProperty(name="Object")
    stage: StringProperty(name="Stage")
    progress: FloatProperty(name="Progress", min=0.0, max=1.0, subtype="FACTOR")
    cancel_requested: BoolProperty(name="Cancel Requested")
    message: StringProperty(name="Last Message")
    preview_running: BoolProperty(name="Preview Running")
    preview_object: StringProperty(name="Preview Object")
    preview_progress: FloatProperty(name="Preview Progress", min=0.0, max=1.0, subtype="FACTOR")
    preview_cancel_requested: BoolProperty(name="Preview Cancel Requested")


CLASSES = (ScanTalkPreferences, ScanTalkTimedMood, ScanTalkObjectSettings, ScanTalkJobState)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.scantalk = PointerProperty(type=ScanTalkObjectSettings)
    bpy.types.WindowManager.scantalk_job = PointerProperty(type=ScanTalkJobState)


def unregister() -> None:
    del bpy.types.WindowManager.scantalk_job
    del bpy.types.Object.scantalk
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)


def preferences(context: bpy.types.Context | None = None) -> ScanTalkPreferences | None:
    """The add-on preferences, or None when the module was loaded without being enabled."""
    ctx = context or bpy.context
    addon = ctx.preferences.addons.get(ADDON_ID)
    return addon.preferences if addon is not None else None
