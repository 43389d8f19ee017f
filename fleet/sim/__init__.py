"""The fast formation simulator: fixed-step, vectorised over robots and Monte-Carlo runs."""
