"""Simulation against measurement: the comparison, its figures and the HTML report."""
