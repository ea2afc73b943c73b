"""The experiments: the paper's scenarios run through the engine on the project's FMUs.

``scenarios`` defines the plants, controllers and timing; ``metrics`` the
tracking figures; ``runs`` one scenario x controller and the report of all;
``sweep`` parameter sweeps on dask.distributed; ``demo`` the ``flexcosim
demo`` run.
"""
