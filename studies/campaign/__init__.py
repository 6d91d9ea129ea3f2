"""Robustness campaigns: Monte Carlo / quasi-Monte Carlo over vehicles, roads and controllers,
run as chunks of the batch evaluator on a Dask cluster (docs/campaigns.md)."""
