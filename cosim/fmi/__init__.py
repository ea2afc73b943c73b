"""FMI building blocks: what the project's FMUs are made of and built with.

Inside an FMU (the modules :data:`cosim.fmi.export.GLUE` lists, bundled with
each one, standard library only besides the version's packager):

* ``adapter``: the version-neutral model core every model subclasses
  (variable table, call sequence, checks, lazy outputs, state);
* ``window``: the values the core shares with the C front binary;
* ``naming``: platform folders, FMI 3.0 types, array elements and layout;
* ``fmi2`` / ``fmi3``: the thin FMI 2.0 (pythonfmu) and FMI 3.0
  (pythonfmu3) layers; an FMU bundles the one of its version;
* ``robot``: the record an n-joint robot's FMUs are made from;
* ``jit``: the switch and cache of the models' optional numba kernels.

Building them: ``specs`` lists the FMUs; ``export`` builds them for either
version, with the front binaries of ``native/``; ``description`` writes their
modelDescription.xml; ``crosscheck`` writes the FMI cross-check files beside
each built FMI 2.0 FMU.

Kept free of imports: FMUs bundle this file, and hosts run it with only the
standard library and pythonfmu or pythonfmu3.
"""
