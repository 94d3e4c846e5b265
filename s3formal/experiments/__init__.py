"""Experiment sweeps that reproduce the paper's tables: TOML configs, a local/Ray runner, aggregation.

See ``docs/EXPERIMENTS.md``. Submodules: :mod:`~s3formal.experiments.config` (the TOML format; its
dataclasses live in :mod:`~s3formal.experiments.entries`), :mod:`~s3formal.experiments.runner`
(``run_experiment``), :mod:`~s3formal.experiments.aggregate` (tables) and
:mod:`~s3formal.experiments.plots` (the report's figures). Nothing heavy is imported here.
"""

from __future__ import annotations
