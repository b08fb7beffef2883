"""Studies above the physics core: sweeps, the paper's figures, the optimiser,
the wall and hydrodynamics comparisons, and the report they write into."""
