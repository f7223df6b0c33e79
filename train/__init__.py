"""Residual reinforcement learning on top of the analytic controllers."""
