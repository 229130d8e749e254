"""Depth Pose: a personalized, rigged, posed 3D human from depth-camera captures.

This file only registers. It never imports bpy at module level, so
``depth_pose.core`` (and the headless CLI) import without Blender.
"""


def _modules():
    """Submodules with register()/unregister(), in registration order."""
    from . import props, prefs, operators, panels, cli
    from .blend import reshape, retarget
    return (props, prefs, operators, panels, retarget, reshape, cli)


def register():
    for module in _modules():
        module.register()


def unregister():
    for module in reversed(_modules()):
        module.unregister()
