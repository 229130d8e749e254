"""The Blender side of the add-on (bpy): scene objects, keyframes, operators' helpers.

``retarget.py``: the fitted motion baked onto the user's own armature; ``restpose.py``:
the rig's rest pose as captured, T or A; ``reshape.py``: reshaped bodies exported per frame.
"""
