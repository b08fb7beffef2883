"""The band structure of the chain's Newton-Euler system (chain._pattern):
each body's force and torque balance couples it with its neighbours only,
so the system is banded with these half bandwidths."""
KL = KU = 5
