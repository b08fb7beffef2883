"""mml_sim: the magneto-elastic micro-swimmer simulator (physics core + nodes)."""
