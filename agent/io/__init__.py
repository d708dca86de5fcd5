"""Input and output: configuration, measurement files, flight log, checkpoints, maps,
terminal, frames, signals."""
