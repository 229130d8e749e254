"""Operators, one submodule per stage. To add one: import it and list it in _MODULES.

``jobs`` holds the worker-thread/modal machinery the long stages share, ``session``
the per-scene cache between stages (and its load handler).
"""
from . import (bake_completed, build_rig, evaluate, export_animation, export_body_sequence,
               fit_current_frame, fit_poses, import_capture, inspect_capture, reconstruct_body,
               reset_settings, retarget, session)

_MODULES = (
    session,
    import_capture,
    inspect_capture,
    reconstruct_body,
    build_rig,
    fit_poses,
    fit_current_frame,
    evaluate,
    bake_completed,
    export_animation,
    export_body_sequence,
    retarget,
    reset_settings,
)


def register():
    for module in _MODULES:
        module.register()


def unregister():
    for module in reversed(_MODULES):
        module.unregister()
