"""Cost per communication step of the closed loop, FMI 3.0 FMUs beside FMI 2.0 ones.

Run ``python benchmarks/bench_fmi3.py`` from the repository root (options:
``--fmu-dir`` with FMI 2.0 FMUs and its ``fmi3`` subfolder, built if absent;
without it both are built into a temporary folder; ``--steps``,
``--repeats``, ``--controller``). ``flexcosim bench`` times the same FMI 3.0
loop (composite controller) among its other cases; this script is the
short way to it, for either controller, and calls the bench's own
:func:`cosim.tools.bench.loop.measure_fmi3`.

The plant and the controller run through our master (Gauss-Seidel, h = 1 ms)
once with the FMI 2.0 FMUs and once with the FMI 3.0 FMUs, in turns, each in
a master opened beforehand (instantiation is not timed), with the fixed cost
of a run (reset, initialization) removed as the bench does; the script
prints the median cost per step of each, the median of the per-repeat
ratios, and the largest difference of the joint angles between the two.

Where the FMI 3.0 loop used to lose time, and what removed it: the FMI 3.0
layer took the value window's inputs through the model adapter's checked
``set_real`` and published by name lookups (now the model adapter keeps its
own window, as behind the FMI 2.0 front binary), and the master went
through a Python callable per batch that translated ``q[1]``, ``q[2]`` to the
FMI 3.0 arrays (now a batch of whole arrays is fmi3Get/SetFloat64 itself).
What is left is pythonfmu3's C++ call path, about 1 us more than
pythonfmu's per call served in Python (doStep, a controller's outputs after
new inputs), and the check of terminateSimulation after each fmi3DoStep.
Measured figures: docs/studies/speed.md.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmu-dir", default=None, help="FMI 2.0 FMUs here, FMI 3.0 ones in its subfolder fmi3")
    parser.add_argument("--steps", type=int, default=2000, help="communication steps per run (default 2000)")
    parser.add_argument("--repeats", type=int, default=9, help="interleaved runs of each version (default 9)")
    parser.add_argument("--controller", default="composite", help="composite (default) or aim")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        print(f"bench_fmi3: --steps {args.steps} and --repeats {args.repeats} must be >= 1", file=sys.stderr)
        return 2

    from cosim.fmi.export import build_all
    from cosim.tools.bench.loop import fmi3_folder, measure_fmi3
    from cosim.tools.bench.report import FMI3_TARGET

    with tempfile.TemporaryDirectory(prefix="bench_fmi3_") as tmp:
        folder = Path(args.fmu_dir) if args.fmu_dir else Path(tmp)
        if not (folder / "FlexibleJointRobot.fmu").exists():
            build_all(folder, fmi=(2,) if args.fmu_dir else (2, 3))
        if fmi3_folder(folder, log=lambda msg: print(msg, file=sys.stderr))[0] is None:
            print(f"bench_fmi3: no FMI 3.0 FMUs in {folder / 'fmi3'}", file=sys.stderr)
            return 1
        times, diff = measure_fmi3(folder, args.steps, args.repeats, args.controller)
    med = {k: statistics.median(v) for k, v in times.items()}
    ratio = statistics.median(f / g for f, g in zip(times["fmi3"], times["gauss_seidel"]))
    print(f"closed loop (plant + {args.controller}), {args.steps} steps of 1 ms, median of {args.repeats} "
          f"interleaved runs")
    print(f"  FMI 2.0: {med['gauss_seidel']:8.1f} us/step")
    print(f"  FMI 3.0: {med['fmi3']:8.1f} us/step")
    print(f"  ratio FMI 3.0 / FMI 2.0: {ratio:.2f} (per-repeat median; target <= {FMI3_TARGET})")
    print(f"  max |q difference| over 0.2 s: {diff:.3g} rad")
    return 0


if __name__ == "__main__":
    sys.exit(main())
