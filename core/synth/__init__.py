"""Synthetic captures with ground truth: bodies, poses, rooms, sensors and motions.

Everything here exists to test and calibrate the pipeline on captures whose truth is
known; nothing in the pipeline itself imports it. Modules:

- ``captures``: writes a whole capture folder and its ``OUT.truth`` (the public API,
  re-exported below);
- ``body``: the parametric skinned body; ``library``: bodies from ``shared/bodies``;
- ``poses``: standard and test poses, turntable sway; ``motion``: depth videos;
- ``scene``: cameras, sensor noise, props and the depth renderer; ``rooms``: room layouts.
"""
from .captures import (SynthBody, TrackerModel, Truth, read_ply_mesh, read_truth, synthetic_body,
                       tracker_bias, tracker_skeleton, write_synthetic_capture)

__all__ = ["SynthBody", "TrackerModel", "Truth", "read_ply_mesh", "read_truth", "synthetic_body",
           "tracker_bias", "tracker_skeleton", "write_synthetic_capture"]
