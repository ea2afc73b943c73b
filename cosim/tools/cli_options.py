"""Options that several ``flexcosim`` commands share, each defined once.

The arm (``--robot``), its FMU folder (``--fmu-dir``, ``--build``), the
scenario and controller of a loop with the names of both kinds of arm in
their help, ``--master``, ``--set``, ``--reference``, what a run records
(``--output``, ``--output-interval``, ``--results``) and feeds
(``--input``), and a study's dask cluster (``--workers``, ``--scheduler``).
"""
from __future__ import annotations

from typing import List, Tuple

from .cli_inputs import DEFAULT_FMU_DIR, ROBOTS_EXTRA

def robot_option(p) -> None:
    """``--robot`` of the commands that build or run the FMUs of an arm."""
    p.add_argument("--robot", default="paper", metavar="ROBOT",
                   help="the arm: paper (the paper's two-link arm, analytic), an arm of example-robot-data "
                        f"(ur5, panda, ...) or a URDF file; robots need the [robots] extra: {ROBOTS_EXTRA} "
                        "(default: paper)")


def build_option(p) -> None:
    """``--build``: the one way a command writes FMUs into a folder given with ``--fmu-dir``."""
    p.add_argument("--build", action="store_true",
                   help="build the FMUs missing from --fmu-dir into it (without --fmu-dir, missing FMUs "
                        f"are built into {DEFAULT_FMU_DIR} anyway)")


def arm_names(what: str) -> Tuple[List[str], str]:
    """Choices and help of a ``what`` option (``"scenarios"`` or ``"controllers"``) of an arm's loop.

    The choices are the names of either kind of arm, sorted (which pairs
    exist is checked once the arm is known: :func:`cosim.tools.cli_inputs.resolve_robot`);
    the help lists each kind's: ``"the paper's arm: a, b; a robot (--robot): c, d"``.
    """
    from ..experiments.arms import PaperArm, RobotArm

    paper, robot = getattr(PaperArm, what)(), getattr(RobotArm, what)()
    return sorted(set(paper) | set(robot)), f"the paper's arm: {', '.join(paper)}; a robot (--robot): {', '.join(robot)}"


def reference_option(p) -> None:
    """``--reference``: a user's trajectory instead of the controller's internal sine."""
    p.add_argument("--reference", default=None, metavar="REF",
                   help="the trajectory to track, instead of the paper's sine: "
                        "'sine:A=1,1.5;omega=0.628;offset=0,0', "
                        "'multisine:omega=0.314,0.942;A1=1,0.3;A2=1.5,0.2[;phase1=..;phase2=..]', "
                        "'random:SEED[;period=P]' (a random multi-sine within the arm's limits) or a CSV "
                        "file with columns time, qd[1], qd[2] (optionally dqd[i], ddqd[i]; otherwise "
                        "differentiated from a smoothing spline)")


def set_option(p) -> None:
    """``--set NAME=VALUE`` of the commands that run (or write) the loop."""
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="an FMU parameter or unconnected input, set on top of the scenario's and the "
                        "controller's values, e.g. ctrl.k=0.01 or plant.K[1]=300; an array's bare name sets "
                        "every joint (ctrl.Kv=35: Kv[1], Kv[2], ...) (repeatable; a later one wins)")


def closed_loop_options(p) -> None:
    """What ``ssp`` and ``container`` write: one scenario x controller of an arm, from an FMU folder."""
    controllers, controller_names = arm_names("controllers")
    scenarios, scenario_names = arm_names("scenarios")
    p.add_argument("--controller", default="composite", choices=controllers,
                   metavar="CONTROLLER", help=f"the controller: {controller_names}")
    p.add_argument("--scenario", default="nominal", choices=scenarios,
                   metavar="SCENARIO", help=f"the scenario: {scenario_names}")
    fmu_dir_option(p)
    build_option(p)
    robot_option(p)


def loop_options(p, scenario=True):
    """Options shared by `run` (one scenario) and `report` (all, or repeated --scenario/--controller)."""
    from ..experiments.scenarios import STEP, STOP_TIME

    controllers, controller_names = arm_names("controllers")
    if scenario:
        scenarios, scenario_names = arm_names("scenarios")
        p.add_argument("scenario", choices=scenarios, metavar="SCENARIO",
                       help=f"the scenario: {scenario_names}")
        p.add_argument("--controller", default="composite", choices=controllers, metavar="CONTROLLER",
                       help=f"the controller: {controller_names}")
    else:
        p.add_argument("--controller", action="append", choices=controllers, metavar="CONTROLLER",
                       help=f"only these controllers (repeatable; default: every one of the arm: "
                            f"{controller_names})")
    p.add_argument("--stop-time", type=float, default=STOP_TIME, help="horizon [s]")
    p.add_argument("--step", type=float, default=STEP, help="communication step [s]")
    master_option(p)
    fmu_dir_option(p)
    build_option(p)
    robot_option(p)
    set_option(p)


def master_option(p) -> None:
    """``--master``: which of our co-simulation algorithms runs the loop."""
    p.add_argument("--master", default="gauss-seidel", choices=["gauss-seidel", "jacobi"],
                   help="co-simulation algorithm: gauss-seidel (the FMUs stepped in turn, each taking the "
                        "outputs just computed) or jacobi (every FMU takes those of the last communication point)")


def fmu_dir_option(p, robot: bool = True) -> None:
    """``--fmu-dir``; ``robot``: the command takes ``--robot``, whose FMUs have a folder of their own."""
    where = f"{DEFAULT_FMU_DIR}, for a robot {DEFAULT_FMU_DIR}/ROBOT" if robot else f"{DEFAULT_FMU_DIR}"
    p.add_argument("--fmu-dir", default=None,
                   help=f"where the built FMUs are (default: {where}, built there when one is missing)")


def dask_options(p) -> None:
    """``--workers`` or ``--scheduler``: where a study's runs go."""
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None,
                       help="worker processes of a local cluster (default: one per CPU; 0: serial)")
    where.add_argument("--scheduler", default=None, help="address of an existing dask scheduler")


def output_options(p, results_help: str = "the results file in --out; its suffix chooses the format") -> None:
    """``--output``, ``--output-interval`` and ``--results``: what a run's results file holds, and its format."""
    p.add_argument("--output", action="append", default=None, metavar="VAR",
                   help="write only this variable, named as the master knows it, e.g. plant.q[1], ctrl.tau[2], "
                        "plant.K[1], or (run, report, learn) the reference qd[1] (repeatable; default: every output, "
                        "and for run, report and learn qd[i])")
    p.add_argument("--output-interval", type=float, default=None, metavar="SECONDS",
                   help="seconds between recorded rows, a whole multiple of the step (default: every step); "
                        "the metrics come from every step whatever is recorded")
    p.add_argument("--results", default=None, metavar="NAME",
                   help=f"{results_help}: results.csv (default), results.parquet (needs pyarrow) or "
                        "results.npy (the structured array fmpy's simulate_fmu returns, numpy.save)")


def input_option(p) -> None:
    """``--input FILE.csv``: time-varying signals for inputs that no connection drives."""
    p.add_argument("--input", action="append", default=None, metavar="FILE.csv",
                   help="signals for unconnected inputs, e.g. a load disturbance: a CSV with a header "
                        "time,plant.tau_load[1],... (fmpy's input= convention), linear between rows, covering "
                        "the whole run (repeatable)")
