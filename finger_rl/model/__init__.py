"""The model layer: what the finger and the hand are, as data, with no physics run.

- finger.py: Table 1, the joint range, density, frames, passive presets, anthropometry files
- frustum.py: elliptical cone frusta (mass properties, meshes, the Table 1 fit)
- urdf.py: the finger's URDF; hand.py: the hand's anthropometry; hand_urdf.py: the hand's URDF
"""
