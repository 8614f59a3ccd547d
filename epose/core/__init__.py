"""Core: what every layer needs, without TensorFlow.

Modules: ``config`` (the per-phi table), ``naming`` (layer names of the weight
files), ``anchors``, ``preprocessing``, ``geometry`` (rotations, transforms,
projection, cubes, boxes), ``datasets`` (dataset facts as tables) and
``files`` (atomic writing).
"""
