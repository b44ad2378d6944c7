"""Geometry at the bottom of the house: the Lie groups SO(3) / SE(3) (:mod:`geometry.lie`),
rigid transforms and quaternions (:mod:`geometry.transforms`, quaternions w, x, y, z) and the
pinhole camera (:mod:`geometry.camera`). numpy only; every other package may use it, it uses none.
``T_a_b`` maps coordinates in frame b to frame a; metres, radians.
"""
