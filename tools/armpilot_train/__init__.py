"""Train the paper's network on an armpilot dataset (see train.py)."""
