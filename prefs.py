"""Add-on preferences and the stage settings' defaults.

Every stage setting with a user default (``DEFAULTS``) is declared once here, by a
factory, so the scene settings (props.py) and the preferences declare identical
properties; their factory defaults are the core's own (``core_defaults``), never a
repeated number. A scene takes the preferences' values the first time a Depth Pose
operator runs in it, where the user has not changed them already
(:func:`ensure_defaults`); "Reset Settings" copies them again. ``get(context)`` finds
the preferences under any install name.
"""
import bpy
from bpy.props import EnumProperty, FloatProperty, IntProperty


def core_defaults() -> dict:
    """{setting name: the core's default, in the panel's units} of every stage setting:
    ReconstructSettings (0 frames / vertices = all / no decimation, voxel in mm),
    core.rig.build_rig's weights and influences, FitSettings."""
    import inspect

    from .core.fit import FitSettings
    from .core.pipeline import PipelineSettings
    from .core.reconstruct import ReconstructSettings
    from .core.rig import build_rig

    rec, fit, run = ReconstructSettings(), FitSettings(), PipelineSettings()
    rig = inspect.signature(build_rig).parameters
    return {
        "reconstruct_max_frames": rec.max_frames or 0,
        "reconstruct_vertices": rec.target_vertices or 0,
        "voxel_mm": 1000.0 * rec.voxel_size,
        "weights": rig["weights"].default,
        "max_influences": rig["max_influences"].default,
        "solver": fit.solver,
        "correspondences": fit.correspondences,
        "max_iterations": fit.max_iterations,
        "smooth": run.smooth,
        "feet": run.feet,
    }


#: The core's default of every stage setting (read once, at registration).
CORE = core_defaults()


# ---- the settings that have a default in the preferences -----------------------------
# Factories, so the scene group and the preferences declare identical properties.

def _reconstruct_max_frames():
    return IntProperty(name="Frames", default=CORE["reconstruct_max_frames"], min=0,
                       soft_max=360,
                       description="Turntable frames used, evenly spaced over the turn (0 = all)")


def _reconstruct_vertices():
    return IntProperty(name="Vertices", default=CORE["reconstruct_vertices"], min=0,
                       soft_min=1000, soft_max=50000,
                       description="Working resolution of the body mesh (0 = no decimation)")


def _voxel_mm():
    return FloatProperty(name="Voxel (mm)", default=CORE["voxel_mm"], min=1.0, max=50.0,
                         description="TSDF voxel size of the fusion, in millimetres")


def _weights():
    return EnumProperty(name="Weights", default=CORE["weights"], items=(
        ('bone_heat', "Bone Heat", "Heat diffusion from each bone, as Blender's automatic weights"),
        ('joint_contour', "Joint Contour", "The paper's weights from cross-section contours"),
    ), description="How the skinning weights of the body are computed")


def _max_influences():
    return IntProperty(name="Bones per Vertex", default=CORE["max_influences"], min=1, max=8,
                       description="Most bones a vertex follows")


def _solver():
    return EnumProperty(name="Solver", default=CORE["solver"], items=(
        ('articulated', "Articulated", "Joint rotations with fixed bone lengths"),
        ('paper', "Paper (Procrustes)", "The paper's free per-joint Procrustes solver"),
    ), description="How each frame's pose is optimised")


def _correspondences():
    return EnumProperty(name="Matching", default=CORE["correspondences"], items=(
        ('cpd', "Coherent Point Drift", "Truncated CPD correspondences"),
        ('nearest', "Nearest Neighbour", "Closest points"),
    ), description="How model points are matched to the depth points")


def _max_iterations():
    return IntProperty(name="Iterations", default=CORE["max_iterations"], min=1, max=200,
                       description="Iterations per frame at most")


DEFAULTS = {
    "reconstruct_max_frames": _reconstruct_max_frames,
    "reconstruct_vertices": _reconstruct_vertices,
    "voxel_mm": _voxel_mm,
    "weights": _weights,
    "max_influences": _max_influences,
    "solver": _solver,
    "correspondences": _correspondences,
    "max_iterations": _max_iterations,
}


class DEPTHPOSE_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = __package__  # "bl_ext.<repo>.depth_pose" when installed: never hard-code
    __annotations__ = {name: factory() for name, factory in DEFAULTS.items()}

    def draw(self, context):
        layout = self.layout
        layout.label(text="Defaults for new scenes (each scene's settings are in the "
                          "3D Viewport sidebar, Depth Pose tab):")
        col = layout.column()
        col.use_property_split = True
        for name in DEFAULTS:
            col.prop(self, name)


def get(context):
    """This add-on's preferences, or None when loaded without an add-on entry (plain import)."""
    addon = context.preferences.addons.get(__package__)
    return addon.preferences if addon else None


def apply_defaults(settings, preferences, only_untouched: bool = False) -> None:
    """Copy the preferences' defaults into a scene's settings (``Scene.depth_pose``).

    only_untouched: keep any setting the user already changed from the factory default.
    """
    if preferences is None:
        return
    for name in DEFAULTS:
        if only_untouched:
            factory = settings.bl_rna.properties[name].default
            if getattr(settings, name) != factory:
                continue
        setattr(settings, name, getattr(preferences, name))


def ensure_defaults(context) -> None:
    """First Depth Pose operator in a scene: take the preferences' defaults (once)."""
    settings = context.scene.depth_pose
    if not settings.defaults_loaded:
        apply_defaults(settings, get(context), only_untouched=True)
        settings.defaults_loaded = True


register, unregister = bpy.utils.register_classes_factory((DEPTHPOSE_AP_preferences,))
