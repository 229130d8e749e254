"""The Blender side of Depth Pose: every function that reads or writes Blender data.

``core/`` never imports bpy; this package is the other half, split by subject (as
io_scene_gltf2 keeps ``blender/`` beside its pure ``io/``, in small modules as rigify
does). Each module imports only the ones above it in this list, never one below:

* ``ids``: what this add-on's data is (the ``depth_pose_role`` ID property and the
  other property names), finding and removing it by role, collections, the stored
  camera-to-world transform;
* ``mesh``: bulk reads and writes of mesh data (vertices, triangles, evaluated);
* ``clouds``: the imported capture, one point-cloud object per frame;
* ``scan``: the reconstructed body before rigging;
* ``rig``: the armature, the skinned body, its weights, poses on the bones;
* ``actions``: the Action API across Blender versions (shims only);
* ``keys``: pose keys on the rig, keying fits, baking the posed body;
* ``scenefile``: headless scene files (the command line's scene.blend);
* ``reshape``: the rest body as the artist reshaped it (shape keys), and the posed
  body exported per frame;
* ``retarget``: the fitted motion baked onto the user's own armature (bone maps,
  operators, panel).

Operators and panels stay thin on top of these. Blender data: main thread only.
"""
from . import ids, mesh, clouds, scan, rig, actions, keys, scenefile  # noqa: F401  (order)
