"""flexjoint-cosim: co-simulation of flexible-joint robots under adaptive NN control.

Four layers, one subpackage each; a layer imports only layers listed before it:

* ``cosim.fmi``: the FMI building blocks of the project's FMUs (the model
  core that ``plant_fmu`` and ``controller_fmu`` subclass, its thin FMI 2.0
  and 3.0 layers, the names every layer shares, the FMU builder with its C
  front binaries, the cross-check files); it imports no other layer.
* ``cosim.engine``: the co-simulation engine (the master, SSP files, the
  in-process reference loop, the Ecos and libcosim runners) for any FMI 2.0
  and 3.0 Co-Simulation FMUs; of the layers, it imports ``cosim.fmi.naming``.
* ``cosim.experiments``: the arms, the paper's scenarios, metrics, runs, the
  studies on their task layer and the demo; it imports the engine and the
  FMU builder.
* ``cosim.tools``: the ``flexcosim`` command, the host registry, the
  compliance checks and the bench; it imports the three layers above.

Beside the layers, ``cosim.robots`` is the catalogue of n-joint robots
(``--robot``): it makes a robot's record (``cosim.fmi.robot.RobotSpec``) from
a URDF, with Pinocchio; the builder imports it only when it builds a robot.

Kept free of imports, like ``cosim.fmi``: the FMUs bundle parts of this
package and run inside hosts whose Python has only the standard library.
"""

__version__ = "0.1.0"
