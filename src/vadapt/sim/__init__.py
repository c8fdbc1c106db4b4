"""Closed-loop assembly, the batched RK4 simulator and its results."""
