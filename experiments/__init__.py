"""Runnable entry points: python -m experiments.switches / .bring_ball / .door."""
