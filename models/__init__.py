"""The shipped model sets, installed as the package ``csa6d_models`` (package data).

Each folder ``<set>/`` with a ``manifest.toml`` is one set: its checkpoints, its object catalogue
(``catalogue/``) and its model card (``README.md``); ``pipeline.model_choice`` reads them.
"""
