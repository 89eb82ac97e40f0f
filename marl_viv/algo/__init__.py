"""Training glue: only what the libraries (rsl-rl, Stable-Baselines3) do not provide."""
