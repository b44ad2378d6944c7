"""Fitting: depth-based pose fitting of the estimator and of tracking by refinement.

Which model points a camera sees (:mod:`fitting.visibility`: z-buffer, hidden-point removal),
ICP refinement of a pose against the observed depth (:mod:`fitting.refine`, kiss-icp's core),
the verification search over a network's hypotheses (:mod:`fitting.verify`: depth and colour
scores, principal-axis flips), and the worker processes it runs on (:mod:`fitting.pool`).
Configuration: :mod:`fitting.config`. numpy / scipy / kiss-icp; uses :mod:`tracking`'s Lie group,
back-projection and symmetries; no torch, no Zenoh. The estimate stage and the refine mode of
tracking both use it.
"""
