"""Observations: readings (`Data`, `HStopData`), their noise models, and each prepared
as an experiment for repeated solves (`experiments`, padded by `padding`)."""
