"""The ``gps-casadi`` command line: one parser registering every verb (:mod:`.main`)."""
