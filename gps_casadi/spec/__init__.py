"""The declaration layer: the expression language, vehicle models, problems, their typed settings,
the files they are read from, and initial-state sets. Imports only :mod:`gps_casadi.util`."""
