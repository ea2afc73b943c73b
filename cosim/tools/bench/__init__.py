"""``flexcosim bench``: what one 1 ms macro step of the nominal loop costs, and against what.

Measured in one run, as medians over interleaved repeats:

1. ``floor``: two trivial pythonfmu FMUs with exactly the ports (names,
   causalities, declared dependencies) of the plant and controller FMUs,
   stepped by our master (Gauss-Seidel), behind the same front binary as
   ours (which forwards every call: they attach no value window). Their
   ``doStep`` does nothing and their getters read a list, so this is what a
   Python-hosted master pays per macro step for pythonfmu's C++/Python call
   path alone;
2. ``inprocess``: :func:`cosim.engine.loop.run_inprocess` on the plant and controller
   objects, no FMI;
3. ``gauss_seidel`` and 4. ``jacobi``: our master on the nominal SSP file;
   ``fmi3``: the Gauss-Seidel loop again, through the FMI 3.0 builds of the
   same FMUs (the ``fmi3`` folder beside them, built there if missing), timed
   in the same repeats, with its ratio to the FMI 2.0 loop and the largest
   difference of the joint angles between the two;
5. ``ecos``: the Ecos engine of the ecospy wheel on the same SSP file, in
   process (``EcosSimulation``, in a child process because ecospy crashes the
   interpreter at exit) and through the ``ecos`` program.

Ecos in process is timed once after each of our repeats (on the real and on
the floor FMUs), and every ratio is the median of per-repeat ratios: on a
shared machine the speed of the moment varies by tens of percent within a
minute, far more than the differences being measured.

Times are per macro step with the fixed cost of a run (reset, setup,
initialisation; process start and FMU loading for the ``ecos`` program)
removed: our runs subtract a zero-step run, the ``ecos`` program the
difference of a short and a long run. Every run records every step, except
Ecos in process (no writer attached), which favours Ecos.

The bench also checks that accuracy is what it was: the plant against a
tight reference (friction off, ``solve_ivp`` DOP853 at rtol 1e-10, inputs held
per step as in the FMU) and the tracking metrics of the nominal run through
our master (with a digest of its result, so "bit-identical" can be checked),
and that memory stays flat over a long run with recording decimation.

The modules, from the bottom: :mod:`~cosim.tools.bench.timing` (the step, a
case kept open, repeats in turns, medians and per-repeat ratios, child
processes, memory); the benches, each importing only that:
:mod:`~cosim.tools.bench.floor` (1, and the memory check),
:mod:`~cosim.tools.bench.loop` (2 to 4), :mod:`~cosim.tools.bench.peers` (5,
the hosts' whole processes, instantiation), :mod:`~cosim.tools.bench.robots`
(the robots' loops) and :mod:`~cosim.tools.bench.accuracy`;
:mod:`~cosim.tools.bench.report`, the text and the Markdown table; and
:mod:`~cosim.tools.bench.run`, which runs them all (``flexcosim bench``).
"""
from .report import BEGIN, END, FMI3_TARGET, markdown, print_report
from .run import main, run_bench
from .timing import CTRL_ID, PLANT_ID, H

__all__ = ["BEGIN", "CTRL_ID", "END", "FMI3_TARGET", "H", "PLANT_ID", "main", "markdown", "print_report",
           "run_bench"]
