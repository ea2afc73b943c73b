"""The experiments: the paper's scenarios, and a robot's, run through the engine on the project's FMUs.

``arms`` gives the arm an experiment runs on (the paper's two-link arm or a
robot from a URDF) with its scenarios, controllers and FMUs; ``scenarios``
the paper's plants and timing; the controllers are the registry
:mod:`controller_fmu.presets`. ``metrics`` computes the tracking figures,
``references`` reads a user's reference, ``overrides`` checks ``--set``
values, ``runs`` runs one scenario x controller and reports all,
``container`` writes the loop as one FMU, ``demo`` is the ``flexcosim
demo`` run; ``sweep``, ``gains``, ``learning`` and ``longrun`` are the
studies on dask.distributed.
"""
