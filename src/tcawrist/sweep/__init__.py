"""Robustness studies: many closed-loop runs from one declarative spec.

``spec`` (TOML spec, strict validation) -> ``cases`` (expansion, stable ids, resolution to
scenarios) -> ``execute`` (local process pool or Ray, batching, failures) -> ``store``
(crash-safe incremental Parquet, resume) -> ``report`` (distributions, worst cases,
metric against a swept parameter). The command is ``tcawrist sweep``; see docs/sweep.md.
"""
