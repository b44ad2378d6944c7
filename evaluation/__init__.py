"""Evaluation: a pure core on arrays and its tools apart (as evo splits them).

Core: pose accuracy metrics (:mod:`evaluation.metrics`: ADD, ADD-S, AUC), temporal stability
(:mod:`evaluation.stability`: jitter, lag, acceleration, spread), association of results with
ground truth (:mod:`evaluation.association`) and the typed samples and their numbers
(:mod:`evaluation.summary`). Tools: text and JSON reports (:mod:`evaluation.format`); reading
recordings and results from MCAP is :mod:`pipeline.evaluate` (``csa6d eval``), plots
:mod:`pipeline.plots`. numpy / scipy on :mod:`geometry` and :mod:`recordings`' data types; no torch.
"""
