"""Gas-leak localization agent: stable-fluids model, wind from attitude, One-shot Grid Search."""

__version__ = "0.1.0"
