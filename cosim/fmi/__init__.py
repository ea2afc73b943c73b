"""FMI building blocks: what the project's FMUs are made of and built with.

``adapter`` is the FMI side every FMU subclasses (and the only module of
``cosim`` an FMU bundles); ``specs`` lists the FMUs; ``export`` builds them,
with the front binary ``native/fmu_proxy.c``; ``crosscheck`` writes the FMI
cross-check files beside each built FMU.

Kept free of imports: FMUs bundle this file, and hosts run it with only the
standard library and pythonfmu.
"""
