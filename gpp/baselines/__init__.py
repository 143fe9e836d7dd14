"""Baselines every learned policy is measured against: greedy and the exact optimum."""

from gpp.baselines.optimal import OptimalResult, allocation_plans, solve_optimal

__all__ = ["OptimalResult", "allocation_plans", "solve_optimal"]
