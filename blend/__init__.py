"""The Blender side of the add-on (bpy): scene objects, keyframes, operators' helpers.

``retarget.py``: the fitted motion baked onto the user's own armature (bone map panel,
operators); ``reshape.py``: the rest body as the artist reshaped it, and the posed body
exported per frame.
"""
