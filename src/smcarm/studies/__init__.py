"""Studies over many runs: the paper's comparison, Monte Carlo, tuning."""
