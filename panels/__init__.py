"""Sidebar panels (3D Viewport > Depth Pose tab), one per stage.

To add one: import it and list it in _MODULES; main_panel (the parent) stays first.
"""
from . import capture_panel, main_panel, retarget_panel, stage_panels

_MODULES = (
    main_panel,
    capture_panel,
    stage_panels,
    retarget_panel,
)


def register():
    for module in _MODULES:
        module.register()


def unregister():
    for module in reversed(_MODULES):
        module.unregister()
