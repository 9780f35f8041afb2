"""The papers' experiments on the twin: hand-to-hand (seed 2005) and imitation (seed 2004)."""
