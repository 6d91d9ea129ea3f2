"""Experiments that regenerate the paper's results with this implementation.

`studies.experiments.paper` reruns section V (Fig. 7-10) and section VI (Table V) into a folder of
PNGs, a markdown report and a JSON file; `afsmc_cli.experiment_cmd` is the `afsmc experiment` command.
Run choices and the latest measured numbers: docs/experiments.md.
"""
