"""Directing the bubbles (Kim et al. 2012 §4): target shapes (eqs. 4-6) and curve paths (eq. 9), each a
force term of the bubble stage (bubblebatch.sim.terms), with their time windows and metrics."""
