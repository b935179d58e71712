"""The safety report (``cerg-gym report``): the paper's experiments, run and measured."""
