"""flexjoint-cosim: co-simulation of flexible-joint robots under adaptive NN control.

Kept free of imports: the FMUs bundle parts of this package and run inside
hosts whose Python has only the standard library.
"""

__version__ = "0.1.0"
