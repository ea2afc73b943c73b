"""The long-run adaptation study: configurations ranked on their worst case over hours of operation.

Why it exists: the gains study ranked on three periods of one reference and chose settings whose
weights drift without bound (docs/studies/longrun.md). This study cannot be fooled that way:

* every run is long (``horizon``, 1000 s by default, at the FMUs' 1 ms step);
* every configuration runs on a **family** of references (the paper's sine and random
  multi-sines within joint and rate limits, :func:`~cosim.experiments.references.random_multisine`)
  and plants (nominal, +-20 % links, K = 300, K = 50), with encoder-level measurement noise;
* a configuration is **admissible** when it stays bounded (|e| < :data:`DIVERGED_ERROR` after the
  first window) and its effort is at most 1.1x PD's on every member; its **score** is the worst
  error ratio to PD over the family (RMS |e| of the last tenth of the run, worst joint), plus
  :data:`GROWTH_PENALTY` times the largest relative growth of |W0| or |W1| over the last tenth;
* members (references, plants, noise seeds) that the ranking never sees are run for the best
  configurations and reported apart (``heldout``).

The simulator is the in-process loop (:func:`cosim.engine.loop.run_inprocess`) of the same plant
and controller objects the FMUs wrap, which our master reproduces exactly (tests/test_closed_loop);
runs go to dask.distributed worker processes, one run per task, each row appended to
``rows.jsonl`` as it arrives, so an interrupted study resumes where it stopped.

Measurement noise: the controller sees ``q + n_q``, ``q' + n_dq`` (links and motors alike), white,
Gaussian, redrawn every communication step, with :data:`NOISE` standard deviations (a 16-bit
encoder's quantisation is 2 pi / 2^16 / sqrt(12) = 2.8e-5 rad; rates differentiated from it and
filtered at 100 Hz are near 5e-3 rad/s; we use about twice both). Errors are computed from the true
link angles.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from ..fmi.atomic import write_text
from .execution import run_tasks
from .journal import Journal
from .jsonio import write_json
from .sweepkind import legend_if_any, pyplot, save_figure

#: Standard deviations of the measurement noise: angles [rad], rates [rad/s].
NOISE = {"q": 5e-5, "dq": 1e-2}
#: A run has diverged when |e| of a joint exceeds this [rad] after its first window.
DIVERGED_ERROR = 0.5
#: Added to the score per unit of relative weight-norm growth over the last tenth.
GROWTH_PENALTY = 5.0
#: Effort bound of admissibility: RMS |tau| (last tenth, worst joint) over PD's.
EFFORT_BOUND = 1.1
#: Simulated seconds per chunk of a run (bounds the memory of one chunk's rows).
CHUNK = 100.0


@dataclass(frozen=True)
class Case:
    """One long run, a task of the study: the configuration ``config`` (``"pd"`` for the
    baseline), the preset ``base`` of :class:`controller_fmu.composite.CompositeParams` with the
    field changes ``settings``, on the reference ``reference`` (a
    :func:`~cosim.experiments.references.parse_reference` text) and the plant ``plant``
    (:data:`PLANTS`), with the measurement noise of seed ``noise_seed`` (-1: no noise), for
    ``horizon`` simulated seconds."""

    config: str
    base: str
    settings: Dict[str, object]
    reference: str
    plant: str
    noise_seed: int = 0
    horizon: float = 1000.0

    @property
    def key(self) -> str:
        """The case's key in the journal and among the tasks."""
        return f"{self.config}|{self.reference}|{self.plant}|{self.noise_seed}|{self.horizon:g}"

    def owns(self, row: Mapping[str, object]) -> bool:
        """Whether a journal row is this case's (its key says all the case is)."""
        return row.get("key") == self.key


#: Plants of the family, as changes of :class:`plant_fmu.dynamics.ArmParameters`.
PLANTS: Dict[str, Dict[str, object]] = {
    "nominal": {},
    "heavy": {"l": (1.2, 1.2), "m": (0.96, 2.76)},      # +20 % lengths and masses
    "light": {"l": (0.8, 0.8), "m": (0.64, 1.84)},      # -20 %
    "robustness": {"l": (1.2, 0.8), "m": (1.0, 2.0)},   # the paper's Fig. 4 plant
    "stiff": {"K": (300.0, 300.0)},
    "K50": {"K": (50.0, 50.0)},
    "soft": {"K": (30.0, 30.0)},                        # the paper's Fig. 6 plant
}


class NoisyMeasurement:
    """A plant whose read-outs carry white Gaussian noise, redrawn at every step.

    Parameters
    ----------
    plant : plant_fmu.model.FlexibleJointArm
    seed : int
        Seed of ``numpy.random.default_rng``; -1 gives the plant's own values.
    """

    def __init__(self, plant, seed: int, sigma: Mapping[str, float] = NOISE):
        self.plant = plant
        #: the true link angles after each step (the loop records the measured ones)
        self.true_q: List[Tuple[float, ...]] = []
        self._rng = None if seed < 0 else np.random.default_rng(seed)
        self._sigma = (sigma["q"], sigma["dq"])
        self._draw()

    def _draw(self) -> None:
        p = self.plant
        if self._rng is None:
            self.q, self.dq, self.qf, self.dqf = p.q, p.dq, p.qf, p.dqf
            return
        sq, sd = self._sigma
        n = self._rng.standard_normal(8)
        self.q = tuple(np.add(p.q, sq * n[0:2]).tolist())
        self.dq = tuple(np.add(p.dq, sd * n[2:4]).tolist())
        self.qf = tuple(np.add(p.qf, sq * n[4:6]).tolist())
        self.dqf = tuple(np.add(p.dqf, sd * n[6:8]).tolist())

    def step(self, t, h, tau, tau_load=(0.0, 0.0)) -> None:
        self.plant.step(t, h, tau, tau_load)
        self.true_q.append(self.plant.q)
        self._draw()


class ReferencedController:
    """A controller fed an external reference (its ``qd, dqd, ddqd`` inputs) on a fixed grid.

    ``output(t, ...)`` looks the reference up at step ``round((t - t0) / h)`` of a table sampled
    by :meth:`prepare`, the same values a master feeds the controller FMU.
    """

    def __init__(self, controller, reference, step: float):
        self.controller = controller
        self.reference = reference
        self.step = step
        self._t0, self._table = 0.0, None

    def prepare(self, t0: float, t1: float) -> None:
        n = int(round((t1 - t0) / self.step))
        self._t0 = t0
        times = t0 + self.step * np.arange(n + 1)
        self._table = self.reference.sample(times)

    @property
    def diagnostics(self):
        return self.controller.diagnostics

    def output(self, t, q, dq, qf, dqf):
        k = int(round((t - self._t0) / self.step))
        qd, dqd, ddqd = (self._table[j, k].tolist() for j in range(3))
        return self.controller.output(t, q, dq, qf, dqf, qd, dqd, ddqd)

    def advance(self, h: float) -> None:
        self.controller.advance(h)


def controller_params(base: str, settings: Mapping[str, object]):
    """:class:`~controller_fmu.composite.CompositeParams` of a preset with changes, external reference."""
    from controller_fmu.composite import CompositeParams

    return CompositeParams.preset(base, reference="external", **dict(settings))


def run_case(case: Case, step: float = 1e-3, window: Optional[float] = None) -> Dict[str, object]:
    """Run one case; return its row (per-window metrics in ``windows``).

    Windows are the reference's period (20 s when it has none, or ``window``). Per window and
    joint: RMS and max |e| (true angles), RMS |tau|; |W0|, |W1| at the window's end.
    """
    from controller_fmu.composite import CompositeNNController
    from plant_fmu.dynamics import ArmParameters
    from plant_fmu.model import FlexibleJointArm

    from ..engine.loop import run_inprocess
    from .references import parse_reference

    started = time.perf_counter()
    ref = parse_reference(case.reference)
    win = window or ref.period or 20.0
    q0 = ref.evaluate(0.0)[0]
    arm = FlexibleJointArm(ArmParameters().replace(**PLANTS[case.plant]), q0=q0)
    plant = NoisyMeasurement(arm, case.noise_seed)
    ctrl = ReferencedController(CompositeNNController(controller_params(case.base, case.settings)), ref, step)
    record = ["ctrl.tau[1]", "ctrl.tau[2]", "ctrl.W0_norm", "ctrl.W1_norm"]
    windows: List[Dict[str, float]] = []
    diverged_at, cause = None, None
    t = 0.0
    n_windows = int(round(case.horizon / win))
    per_chunk = max(1, int(CHUNK // win))
    w = 0
    while w < n_windows and diverged_at is None:
        count = min(per_chunk, n_windows - w)
        t1 = (w + count) * win
        ctrl.prepare(t, t1)
        plant.true_q = [arm.q]
        rec = run_inprocess(plant, ctrl, t1, step, t0=t, record=record)
        times = rec["time"]
        q = np.array(plant.true_q[:len(times)])
        qd = ctrl._table[0, :len(times)]
        if rec.divergence is not None:
            diverged_at, cause = float(rec.divergence.time), rec.divergence.reason
        tau = np.stack([rec["ctrl.tau[1]"], rec["ctrl.tau[2]"]], axis=1)
        rows, diverged_at, cause = chunk_windows(times, qd - q, tau, rec["ctrl.W0_norm"], rec["ctrl.W1_norm"],
                                                 t, win, w, count, diverged_at, cause)
        windows += rows
        w += count
        t = t1
    return case_row(case, win, windows, n_windows, diverged_at, cause, time.perf_counter() - started)


def chunk_windows(times, e, tau, W0, W1, t, win, first, count, diverged_at, cause):
    """The rows of windows ``first + 1 .. first + count`` of a run, from one chunk of its record.

    ``times`` (N,) the chunk's communication points from ``t``, ``e`` (N, 2) the error of the true
    angles, ``tau`` (N, 2), ``W0`` and ``W1`` (N,) the norms; ``diverged_at`` the time the loop
    stopped (None) and its ``cause``, which an error above :data:`DIVERGED_ERROR` after the first
    window moves earlier. Returns ``(rows, diverged_at, cause)``; no row for a window past
    ``diverged_at``.
    """
    big = np.nonzero((np.abs(e).max(1) > DIVERGED_ERROR) & (times > win))[0]
    if big.size:
        diverged_at = float(times[big[0]])
        cause = f"|e| > {DIVERGED_ERROR} rad"
    windows = []
    for k in range(count):
        a, b = t + k * win, t + (k + 1) * win
        sel = (times >= a - 1e-9) & (times < b - 1e-9)
        if diverged_at is not None and b > diverged_at:
            break
        row = {"window": first + k + 1, "t_end": b}
        for i in (1, 2):
            ei, taui = e[sel, i - 1], tau[sel, i - 1]
            row[f"rms_e_{i}"] = float(np.sqrt(np.mean(ei * ei)))
            row[f"max_e_{i}"] = float(np.max(np.abs(ei)))
            row[f"rms_tau_{i}"] = float(np.sqrt(np.mean(taui * taui)))
        last = int(np.searchsorted(times, b - 1e-9)) - 1
        row["W0_norm"] = float(W0[last])
        row["W1_norm"] = float(W1[last])
        windows.append(row)
    return windows, diverged_at, cause


def case_row(case: Case, win: float, windows, expected: int, diverged_at, cause, wall_time: float):
    """A case's journal row from its windows (:func:`run_case`)."""
    out = {**asdict(case), "key": case.key, "window": win, "windows": windows,
           "status": "ok" if diverged_at is None else "diverged", "diverged_at": diverged_at, "cause": cause,
           "wall_time_s": round(wall_time, 2)}
    out.update(tail_metrics(windows, expected))
    return out


def tail_metrics(windows: Sequence[Mapping[str, float]], expected: int) -> Dict[str, float]:
    """Last-tenth metrics of a run's windows: RMS |e| and |tau| per joint, norm growth.

    ``growth`` is the larger of ``|W|(end) / |W|(0.9 T) - 1`` for W0 and W1 (0 for a zero norm).
    NaN everywhere when the run did not complete all ``expected`` windows.
    """
    nan = {f"tail_e_{i}": math.nan for i in (1, 2)}
    nan.update({f"tail_tau_{i}": math.nan for i in (1, 2)}, growth=math.nan, W0_end=math.nan, W1_end=math.nan)
    if len(windows) < expected or not windows:
        return nan
    tail = windows[-max(1, expected // 10):]
    out = {}
    for i in (1, 2):
        out[f"tail_e_{i}"] = float(np.sqrt(np.mean([r[f"rms_e_{i}"] ** 2 for r in tail])))
        out[f"tail_tau_{i}"] = float(np.sqrt(np.mean([r[f"rms_tau_{i}"] ** 2 for r in tail])))
    start = windows[-len(tail) - 1] if len(windows) > len(tail) else windows[0]
    growth = 0.0
    for name in ("W0_norm", "W1_norm"):
        if start[name] > 0.0:
            growth = max(growth, windows[-1][name] / start[name] - 1.0)
    out.update(growth=growth, W0_end=windows[-1]["W0_norm"], W1_end=windows[-1]["W1_norm"])
    return out


# ------------------------------------------------------------------ the study
@dataclass
class StudyPlan:
    """Configurations and the two families of a study."""

    configs: Dict[str, Dict[str, object]]
    references: List[str]
    plants: List[str]
    heldout_references: List[str]
    heldout_plants: List[str]
    #: Every configuration is this preset with :attr:`gains`, then its own settings. The study's
    #: base is the gains study's gains on the paper's law, not ``composite-tuned`` (whose law is
    #: this study's result: a configuration must mean the same before and after the choice).
    base: str = "composite"
    gains: Dict[str, object] = dataclasses.field(default_factory=lambda: dict(_tuned_gains()))
    horizon: float = 1000.0
    noise_seeds: Sequence[int] = (0,)
    heldout_noise_seeds: Sequence[int] = (7,)
    finalists: int = 2
    #: Plants of the paper's claims outside the family (the soft arm, K = 30), run for the winner,
    #: the winner without the corrective torque and PD on the first reference; reported apart.
    claim_plants: Sequence[str] = ("soft",)
    #: A screen on the first :attr:`screen_members` members: when > 0, only the ``screen``
    #: configurations bounded there within the effort bound, with the lowest worst error ratio to
    #: PD (members where PD diverged count for boundedness only), and those of :attr:`keep`, run
    #: on the other members (0: every configuration that stays bounded).
    screen: int = 0
    screen_members: int = 1
    keep: Sequence[str] = ()
    #: Configurations run on the held-out family besides the finalists, whatever their rank: a
    #: named preset chosen on goals of its own (the held-out members stay unseen by the choice).
    heldout_also: Sequence[str] = ()
    #: Admissible effort: RMS |tau| of the last tenth at most this times PD's on every member.
    effort_bound: float = EFFORT_BOUND

    def screened(self, rows: Sequence[Mapping[str, object]]) -> List[str]:
        """The configurations that pass the screen (:attr:`screen`) on the screening members' ``rows``."""
        worst_error: Dict[str, float] = {}
        out = set()
        for r in ratios(rows):
            if r["status"] != "ok" or r["effort_ratio"] > self.effort_bound:
                out.add(r["config"])
            elif math.isfinite(r["error_ratio"]):
                worst_error[r["config"]] = max(worst_error.get(r["config"], 0.0), r["error_ratio"])
        fit = sorted((e, name) for name, e in worst_error.items() if name not in out)
        chosen = {name for _, name in fit[:self.screen]} | set(self.keep)
        return [n for n in self.configs if n in chosen]

    def members(self) -> List[tuple]:
        """The ranking family: ``(reference, plant, noise seed)``, reference-major."""
        return [(ref, plant, seed) for ref in self.references for plant in self.plants for seed in self.noise_seeds]

    def member_cases(self, member, names: Optional[Sequence[str]] = None) -> List[Case]:
        """PD and the configurations ``names`` (default all) on one member of the family."""
        ref, plant, seed = member
        names = list(self.configs) if names is None else names
        return ([Case("pd", "pd", {}, ref, plant, seed, self.horizon)]
                + [Case(n, self.base, self.settings(n), ref, plant, seed, self.horizon) for n in names])

    def settings(self, name: str, **changes) -> Dict[str, object]:
        """The full settings of configuration ``name`` on :attr:`base`: the gains, its own, ``changes``."""
        return {**self.gains, **self.configs[name], **changes}

    def ranking_cases(self) -> List[Case]:
        return [c for m in self.members() for c in self.member_cases(m)]

    def claim_cases(self, winner: str) -> List[Case]:
        """PD, ``winner`` and ``winner`` at gamma = 0 on :attr:`claim_plants` (first reference, first seed)."""
        ref, seed = self.references[0], self.noise_seeds[0]
        return [c for plant in self.claim_plants for c in (
            Case("pd", "pd", {}, ref, plant, seed, self.horizon),
            Case(winner, self.base, self.settings(winner), ref, plant, seed, self.horizon),
            Case(f"{winner}-rigid", self.base, self.settings(winner, gamma=0.0), ref, plant, seed,
                 self.horizon))]

    def rigid_of(self, names: Sequence[str]) -> Dict[str, Dict[str, object]]:
        """``{"<first>-rigid": its own settings}``: the first of ``names`` without the corrective
        torque (gamma = 0, the ``rigid-tuned`` preset's law); empty if it has none already."""
        if not names or self.settings(names[0]).get("gamma", None) == 0.0:
            return {}
        return {f"{names[0]}-rigid": {**self.configs[names[0]], "gamma": 0.0}}

    def heldout_cases(self, names: Sequence[str], rigid: bool = True) -> List[Case]:
        """PD and the configurations ``names`` on the held-out family; with ``rigid``, also the
        first of them without the corrective torque (:meth:`rigid_of`)."""
        settings = {n: self.settings(n) for n in names}
        if rigid:
            settings.update({n: {**self.gains, **c} for n, c in self.rigid_of(names).items()})
        cases = []
        for ref in self.heldout_references:
            for plant in self.heldout_plants:
                for seed in self.heldout_noise_seeds:
                    cases.append(Case("pd", "pd", {}, ref, plant, seed, self.horizon))
                    for name, values in settings.items():
                        cases.append(Case(name, self.base, values, ref, plant, seed, self.horizon))
        return cases


def ratios(rows: Sequence[Mapping[str, object]]) -> List[Dict[str, object]]:
    """Each non-PD row with its error and effort ratios to PD on the same member (worst joint)."""
    pd = {(r["reference"], r["plant"], r["noise_seed"]): r for r in rows if r["config"] == "pd"}
    out = []
    for r in rows:
        if r["config"] == "pd":
            continue
        base = pd.get((r["reference"], r["plant"], r["noise_seed"]))
        e = t = math.nan
        if base is not None and r["status"] == "ok" and base["status"] == "ok":
            e = max(r[f"tail_e_{i}"] / base[f"tail_e_{i}"] for i in (1, 2))
            t = max(r[f"tail_tau_{i}"] / base[f"tail_tau_{i}"] for i in (1, 2))
        out.append({**r, "error_ratio": e, "effort_ratio": t})
    return out


def worst(values) -> float:
    """The largest of the finite ``values`` (NaN if none): a member where PD diverged has no ratio."""
    return max((v for v in values if math.isfinite(v)), default=math.nan)


def runs_by_config(rows: Sequence[Mapping[str, object]]) -> Tuple[Dict[str, List[Dict[str, object]]], int]:
    """The non-PD rows with their ratios (:func:`ratios`) per configuration, and the most runs any has."""
    grouped: Dict[str, List[Dict[str, object]]] = {}
    for r in ratios(rows):
        grouped.setdefault(r["config"], []).append(r)
    return grouped, max((len(mine) for mine in grouped.values()), default=0)


def rank(rows: Sequence[Mapping[str, object]], effort_bound: float = EFFORT_BOUND) -> List[Dict[str, object]]:
    """Configurations, best first: admissible before not, then by score (module docstring);
    admissible: bounded everywhere with an effort ratio at most ``effort_bound``.

    A configuration bounded on fewer members than the most any ran on was screened out
    (:attr:`StudyPlan.screen`): not admissible, its ``diverged`` says so.
    """
    grouped, most = runs_by_config(rows)
    table = []
    for name, mine in grouped.items():
        bounded = all(r["status"] == "ok" for r in mine)
        screened_out = bounded and len(mine) < most
        worst_e = worst(r["error_ratio"] for r in mine) if bounded else math.inf
        worst_t = worst(r["effort_ratio"] for r in mine) if bounded else math.inf
        growth = worst(r["growth"] for r in mine) if bounded else math.inf
        admissible = bounded and not screened_out and worst_t <= effort_bound
        score = worst_e + GROWTH_PENALTY * max(0.0, growth) if bounded else math.inf
        table.append({"config": name, "members": len(mine), "bounded": bounded, "admissible": admissible,
                      "worst_error_ratio": worst_e, "worst_effort_ratio": worst_t, "worst_growth": growth,
                      "score": score,
                      "diverged": [f"{r['reference']} / {r['plant']} at {r['diverged_at']:.1f} s"
                                   if r["diverged_at"] is not None else f"{r['reference']} / {r['plant']} {r['status']}"
                                   for r in mine if r["status"] != "ok"]
                      + ([f"screened out after {len(mine)} of {most} members"] if screened_out else [])})
    table.sort(key=lambda r: (not r["admissible"], r["score"]))
    return table


def lost_case_row(case: Case, error: BaseException) -> Dict[str, object]:
    """The row of a case whose task made none: status ``timed out`` or ``crashed`` (``error``'s
    own, :data:`cosim.experiments.execution.LOST_STATUSES`), its cause, no windows, NaN metrics
    and no task time (none came back)."""
    from .references import parse_reference

    win = parse_reference(case.reference).period or 20.0
    row = case_row(case, win, [], int(round(case.horizon / win)), None, f"{type(error).__name__}: {error}"[:300], 0.0)
    row["status"] = getattr(error, "status", "error")
    return row


def case_key(row: Mapping[str, object]) -> Optional[str]:
    """The key of the case a journal row belongs to."""
    return row.get("key")


def run_cases(cases: Sequence[Case], rows_file: Path, workers: int = 2, progress: bool = True,
              runner=None, task_timeout: Optional[float] = None) -> List[Dict[str, object]]:
    """The rows of ``cases``: those of the journal ``rows_file``, the others run and appended to it.

    ``runner(cases, workers, callback)`` first runs the missing cases it covers and returns the
    others (:func:`cosim.experiments.studysim.longrun_runner`, the study simulator); the rest
    are each :func:`run_case`, on a local cluster of ``workers`` dask processes (0, or a
    single case without ``task_timeout``: here, serially). With ``task_timeout``, a case still
    running on a worker after that many seconds is stopped, and its row (as that of a case whose
    workers died under it) is :func:`lost_case_row`'s; without, such a case raises here.
    """
    journal = Journal(rows_file, case_key)
    done = journal.rows(cases)
    todo = [c for c in cases if c.key not in done]
    with journal.writer(append=True) as write:
        def keep(row):
            done[row["key"]] = row
            write(row)

        if runner is not None and todo:
            todo = runner(todo, workers, keep)
        serial = len(todo) <= 1 and task_timeout is None
        run_tasks(run_case, todo, workers=0 if serial else workers, progress=progress, desc="long runs", retries=0,
                  callback=keep, task_timeout=task_timeout,
                  lost=None if task_timeout is None else lost_case_row)
    return [done[c.key] for c in cases]


def _tuned_gains() -> Dict[str, object]:
    from controller_fmu.composite import TUNED_GAINS

    return TUNED_GAINS


#: The study behind the presets (docs/study/longrun/): 9 configurations of the robust laws on the
#: gains of the previous ``composite-tuned``, ranked on 2 references x 3 plants, held out on 2 other
#: references x 2 other plants with another noise seed.
DEFAULT_PLAN = StudyPlan(
    configs={
        "emod": {},                                             # the previous preset: e-modification only
        "proj20": {"M0": 20.0, "M1": 10.0},
        "proj28": {"M0": 28.0, "M1": 14.0},
        "proj40": {"M0": 40.0, "M1": 20.0},
        "proj60": {"M0": 60.0, "M1": 30.0},
        "proj40-dz": {"M0": 40.0, "M1": 20.0, "r_dead": 0.02},
        "sigma": {"sigma_mod": 0.005},
        "sigma-proj28": {"sigma_mod": 0.005, "M0": 28.0, "M1": 14.0},
        "sigma2-proj28": {"sigma_mod": 0.02, "M0": 28.0, "M1": 14.0},
    },
    references=["sine:A=2,3;omega=0.3141592653589793", "random:0"],
    plants=["nominal", "stiff", "K50"],
    heldout_references=["random:1;period=12", "random:2;period=30"],
    heldout_plants=["heavy", "light"],
)


# ------------------------------------------------------------------ tables and the command
def _fmt(v, fmt="{:.3f}") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return fmt.format(v)


def member_table(rows: Sequence[Mapping[str, object]]) -> str:
    """Markdown: every run with its last-tenth errors, ratios to PD, norms and growth."""
    lines = ["| configuration | reference | plant | status | RMS e1, e2 (last tenth) [rad] | error / PD "
             "| effort / PD | W0, W1 at the end | growth, last tenth |",
             "|---|---|---|---|---|---|---|---|---|"]
    by_key = {r["key"]: r for r in ratios(rows)}
    for r in rows:
        x = by_key.get(r["key"], r)
        status = r["status"] if r["status"] == "ok" else f"diverged at {r['diverged_at']:.1f} s"
        lines.append(f"| {r['config']} | `{r['reference']}` | {r['plant']} | {status} "
                     f"| {_fmt(r['tail_e_1'], '{:.4f}')}, {_fmt(r['tail_e_2'], '{:.4f}')} "
                     f"| {_fmt(x.get('error_ratio'))} | {_fmt(x.get('effort_ratio'))} "
                     f"| {_fmt(r['W0_end'], '{:.1f}')}, {_fmt(r['W1_end'], '{:.1f}')} "
                     f"| {_fmt(r['growth'], '{:+.2%}')} |")
    return "\n".join(lines) + "\n"


def setting_text(v) -> str:
    """A setting as the tables show it: a gain equal on every joint as one number."""
    if isinstance(v, (tuple, list)):
        return f"{v[0]:g}" if len(set(v)) == 1 else ", ".join(f"{x:g}" for x in v)
    return f"{v:g}"


def ranking_table(ranked: Sequence[Mapping[str, object]], configs: Mapping[str, Mapping[str, object]]) -> str:
    lines = ["| rank | configuration | settings | bounded | admissible | worst error / PD | worst effort / PD "
             "| worst growth | score | diverged |", "|---:|---|---|---|---|---|---|---|---|---|"]
    for k, r in enumerate(ranked, start=1):
        settings = ", ".join(f"{a} = {setting_text(b)}" for a, b in configs.get(r["config"], {}).items()) \
            or "(the gains only)"
        lines.append(f"| {k} | {r['config']} | {settings} | {'yes' if r['bounded'] else 'no'} "
                     f"| {'yes' if r['admissible'] else 'no'} | {_fmt(r['worst_error_ratio'])} "
                     f"| {_fmt(r['worst_effort_ratio'])} | {_fmt(r['worst_growth'], '{:+.2%}')} "
                     f"| {_fmt(r['score'])} | {'; '.join(r['diverged']) or '-'} |")
    return "\n".join(lines) + "\n"


def plot_norms(rows: Sequence[Mapping[str, object]], path: Path, title: str) -> Path:
    """|W0| (solid) and |W1| (dashed) against time, one panel per configuration, a line per member."""
    plt = pyplot()
    configs = [c for c in dict.fromkeys(r["config"] for r in rows) if c != "pd"]
    fig, axes = plt.subplots(len(configs), 1, figsize=(7.5, 2.2 * len(configs) + 0.8), sharex=True, squeeze=False)
    members = list(dict.fromkeys((r["reference"], r["plant"]) for r in rows))
    for ax, config in zip(axes[:, 0], configs):
        for r in rows:
            if r["config"] != config:
                continue
            color = f"C{members.index((r['reference'], r['plant'])) % 10}"
            t = [w["t_end"] for w in r["windows"]]
            label = f"{r['reference'][:18]} / {r['plant']}" + ("" if r["status"] == "ok" else " (diverged)")
            ax.plot(t, [w["W0_norm"] for w in r["windows"]], "-", lw=1, color=color, label=label)
            ax.plot(t, [w["W1_norm"] for w in r["windows"]], "--", lw=1, color=color)
        ax.set_ylabel(f"{config}\n|W0|, |W1|--")
        ax.grid(alpha=0.3)
    legend_if_any(axes[0, 0], fontsize=6, loc="upper left", ncol=2)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(title)
    return save_figure(fig, path)


def study(out, plan: StudyPlan = DEFAULT_PLAN, workers: int = 2, progress: bool = True,
          runner=None, report=None, task_timeout: Optional[float] = None) -> Dict[str, object]:
    """Rank ``plan``'s configurations, hold out its other members for the finalists, write the tables.

    ``runner``: what runs the cases it covers (:func:`run_cases`; None: :func:`run_case` for all).
    ``report(out, rows, plan)``: more tables from the ranking rows (the frontier study's,
    :func:`cosim.experiments.frontier.write_frontier`), returning the paths it wrote.
    ``task_timeout``: seconds a case may run on a worker (:func:`run_cases`).

    Files in ``out``: ``rows.jsonl`` (every run, appended as it ends; rerunning resumes),
    ``ranking.md``, ``members.md``, ``heldout.md``, ``norms.png``, ``heldout_norms.png`` and
    ``summary.json`` (the ranking, the finalists, the cost per simulated second; written last,
    so it is there only when the files beside it are of one finished study). Each file is
    written aside and renamed (:func:`cosim.fmi.atomic.replaced`); the journal survives a stop
    at any byte (:mod:`cosim.experiments.journal`), and a study stopped and run again gives the
    uninterrupted study's tables.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows_file = out / "rows.jsonl"
    # written last: a summary.json in out says that the files beside it are of one finished study
    (out / "summary.json").unlink(missing_ok=True)
    # member by member; a configuration that diverged is out and is not run on the members after
    # (it cannot become admissible), which keeps the study's cost on the ones that may be
    alive = list(plan.configs)
    ranking_rows: List[Dict[str, object]] = []
    for k, member in enumerate(plan.members()):
        rows = run_cases(plan.member_cases(member, alive), rows_file, workers, progress, runner, task_timeout)
        ranking_rows += rows
        alive = [n for n in alive if all(r["status"] == "ok" for r in rows if r["config"] == n)]
        if plan.screen and k + 1 == plan.screen_members:
            alive = [n for n in plan.screened(ranking_rows) if n in alive]
    ranked = rank(ranking_rows, plan.effort_bound)
    finalists = [r["config"] for r in ranked if r["admissible"]][:plan.finalists] or [ranked[0]["config"]]
    also = [n for n in plan.heldout_also if n not in finalists]
    held_rows = run_cases(plan.heldout_cases(finalists + also), rows_file, workers, progress, runner, task_timeout)
    held = rank(held_rows, plan.effort_bound)
    claim_rows = (run_cases(plan.claim_cases(finalists[0]), rows_file, workers, progress, runner, task_timeout)
                  if plan.claim_plants else [])
    noise = f"measurement noise sigma_q = {NOISE['q']:g} rad, sigma_dq = {NOISE['dq']:g} rad/s"
    head = (f"{plan.horizon:g} s per run at a 1 ms step, {noise}; ratios to PD on the same member over "
            f"the last tenth of the run (worst joint); growth of |W0|, |W1| over the last tenth.\n\n")
    write_text(out / "ranking.md", head + ranking_table(ranked, plan.configs))
    write_text(out / "members.md", head + member_table(ranking_rows))
    shown = {**plan.configs, **plan.rigid_of(finalists)}
    write_text(
        out / "heldout.md", head + "Held-out references, plants and noise seed (never seen by the ranking); `-rigid`: the "
        "winner without the corrective torque (gamma = 0):\n\n"
        + ranking_table(held, shown) + "\n" + member_table(held_rows))
    write_text(
        out / "claims.md", head + f"The winner, the winner at gamma = 0 (`-rigid`) and PD on the claims' other plants "
        f"({', '.join(plan.claim_plants) or 'none'}), first reference:\n\n" + member_table(claim_rows))
    files = [out / n for n in ("rows.jsonl", "ranking.md", "members.md", "heldout.md", "claims.md")]
    files.append(plot_norms(ranking_rows, out / "norms.png", "weight norms, ranking family"))
    files.append(plot_norms(held_rows, out / "heldout_norms.png", "weight norms, held-out family"))
    if report is not None:
        files += report(out, ranking_rows, plan)
    every = list(ranking_rows) + list(held_rows) + list(claim_rows)
    simulated = sum(r["window"] * len(r["windows"]) for r in every)
    busy = sum(r["wall_time_s"] for r in every)
    info = {"horizon": plan.horizon, "noise": NOISE, "configs": plan.configs, "references": plan.references,
            "plants": plan.plants, "heldout_references": plan.heldout_references,
            "heldout_plants": plan.heldout_plants, "runs": len(every), "finalists": finalists,
            "ranking": ranked, "heldout": held, "task_seconds": round(busy, 1),
            "task_seconds_per_simulated_second": busy / simulated if simulated else math.nan,
            "files": [p.name for p in files]}
    write_json(out / "summary.json", info)
    files.append(out / "summary.json")
    return info
