"""ScanTalk engine: animate any face mesh from speech, on the CPU, without Blender.

This package never imports bpy, and importing it pulls in no heavy dependency (torch, scipy,
trimesh load only in the modules that need them), so the Blender add-on can import its light
modules (errors, jobs, timing, formats) in Blender's own process.
"""

__version__ = "0.1.0"
