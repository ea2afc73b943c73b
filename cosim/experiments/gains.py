"""The study of the controller's open settings (``flexcosim sweep gains``).

The paper gives the NN controller's gains but not its hidden sizes, the draw
of its first layers or its Table 1, and with its gains the networks stop
learning after one period of the reference. This module asks which settings
decide learning: it draws configurations of the composite controller
(:data:`SPACE`: e-modification gain ``k``, adaptation gains ``Gamma0``,
``Gamma1``, hidden sizes ``s0``, ``s1``, the range ``v_scale`` and seed of V,
``Ku``, ``Kf``), at random or on a grid (``--grid NAME=v1,v2,...``), runs each
on several plants for whole periods of the reference, and scores it against
the PD controller on the same plant: the last period's RMS ``|e|`` and RMS
``|tau|`` as ratios to PD's (so error and effort are read side by side), the
ratio of the last to the first period (learning), and whether the error fell
in every period.

Configurations are *selected* on some plants (``select``) and *reported* on
all, so the table shows how the winners do on plants they were not chosen on;
the seeds of V used for selection are the sampled ones, and a preset is
checked on other seeds with a grid over ``seed``.

Kv and Lambda stay at the base preset's values unless given in a grid
(claim 5 of the paper: no high-gain feedback).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from controller_fmu.presets import INTEGER_SETTINGS, SETTINGS
from controller_fmu.presets import composite_parameters as fmu_parameters

from ..fmi.atomic import write_text
from . import lookup
from .jsonio import write_json
from .periods import PERIOD, horizon
from .sweepkind import SweepKind, pyplot, save_figure
from .tasks import LEARNING_SUMMARY, Sample

#: Controller every configuration is scored against (same plant, same periods).
BASELINE = "pd"
#: Plants of the study when none is given, and those the configurations are selected on.
DEFAULT_PLANTS = ("nominal", "stiff", "robustness", "K=50")
DEFAULT_SELECT = ("nominal", "stiff")
#: Configurations drawn when none is given, and periods per run.
DEFAULT_SAMPLES = 30
DEFAULT_PERIODS = 3
#: Largest ratio of RMS |tau| to PD's that still counts as comparable effort (claim 5).
EFFORT_LIMIT = 1.1


@dataclass(frozen=True)
class Setting:
    """One dimension of the random search: the field ``name`` of
    :class:`controller_fmu.composite.CompositeParams`, drawn log-uniform (``log``)
    or uniform on ``[low, high]``, or uniformly among ``choices`` when given
    (integers: hidden sizes, seed)."""

    name: str
    low: float = 0.0
    high: float = 0.0
    log: bool = True
    choices: Optional[Tuple] = None

    def draw(self, rng: np.random.Generator):
        """One value from ``rng`` (``numpy.random.Generator``)."""
        if self.choices is not None:
            return self.choices[int(rng.integers(len(self.choices)))]
        if self.log:
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        return float(rng.uniform(self.low, self.high))


#: The random search's space, narrowed by one-at-a-time pilot runs around
#: the paper's point (10 periods in process, nominal plant unless said):
#: k >= 0.01 freezes learning after the first period, k <= 0.003 keeps it
#: going; Gamma0 s0 above about 100 makes the error jump between periods
#: (steep features excite the fast stick-slip mode), Gamma0 = 1000 diverges;
#: s0 = 40 beats 10, v_scale 2-3 beats 1 and 0.3; s1 = 40 chatters (the
#: corrective network's input holds tau0 ~ 40 N.m and saturates its
#: sigmoids); Kf = 1 and Kf >= 6 destabilise the fast loop at K = 100, Kf = 3
#: at K = 30; Ku changes the error by under 3 %. Seeds 0 and 1 of V are the
#: selection seeds; other seeds are kept for the held-out check.
SPACE: Tuple[Setting, ...] = (
    Setting("k", 1e-4, 1e-2),
    Setting("Gamma0", 0.5, 10.0),
    Setting("Gamma1", 0.5, 20.0),
    Setting("hidden0", choices=(20, 40, 80)),
    Setting("hidden1", choices=(5, 10)),
    Setting("v_scale", 0.5, 4.0),
    Setting("Ku", 0.5, 20.0),
    Setting("Kf", 1.5, 4.0, log=False),
    Setting("seed", choices=(0, 1)),
)


def plant_parameters(spec: str) -> Dict[str, float]:
    """Plant FMU parameters of a plant given by name.

    ``spec`` is a scenario name (``nominal``, ``robustness``, ``stiff``,
    ``soft``: their plant) or comma-separated assignments, where a name
    without an index sets both joints: ``"K=50"``, ``"K=50,m[2]=3"``.
    """
    if spec in lookup.scenario_names():
        return lookup.scenario(spec)[0]
    out: Dict[str, float] = {}
    for part in spec.split(","):
        name, sep, text = part.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"plant {spec!r}: expected a scenario ({', '.join(lookup.scenario_names())}) "
                             f"or NAME=VALUE[,NAME=VALUE...]")
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"plant {spec!r}: {text.strip()!r} is not a number") from None
        if not math.isfinite(value):
            raise ValueError(f"plant {spec!r}: {name} = {value!r} is not finite")
        # per-joint parameters without an index set both joints; g0 is the plant's only scalar
        if "[" in name or name == "g0":
            out[name] = value
        else:
            out.update({f"{name}[1]": value, f"{name}[2]": value})
    return out


def parse_grid(items: Sequence[str]) -> Dict[str, List[float]]:
    """``["k=0.1,0.01", "hidden0=10,20"]`` -> ``{"k": [0.1, 0.01], "hidden0": [10, 20]}``."""
    grid: Dict[str, List[float]] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not text.strip():
            raise ValueError(f"--grid {item!r}: expected NAME=V1,V2,...")
        fmu_parameters({name: 0})  # raises for an unknown name
        values = []
        for part in text.split(","):
            try:
                v = float(part)
            except ValueError:
                raise ValueError(f"--grid {item!r}: {part.strip()!r} is not a number") from None
            if name in INTEGER_SETTINGS:
                if v != int(v):
                    raise ValueError(f"--grid {item!r}: {name} takes integers, got {part.strip()!r}")
                v = int(v)
            values.append(v)
        if name in grid:
            raise ValueError(f"--grid {name} given twice")
        grid[name] = values
    return grid


def configurations(n: Optional[int] = None, seed: int = 0, grid: Optional[Mapping[str, Sequence]] = None,
                   space: Sequence[Setting] = SPACE) -> List[Dict[str, float]]:
    """The settings of each configuration: ``n`` random draws, or the cross product of ``grid``."""
    if grid:
        names = list(grid)
        return [dict(zip(names, values)) for values in itertools.product(*(grid[k] for k in names))]
    n = DEFAULT_SAMPLES if n is None else n
    if n < 1:
        raise ValueError(f"the number of configurations must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    return [{s.name: s.draw(rng) for s in space} for _ in range(n)]


def baseline_overrides(overrides: Mapping[str, object]) -> Dict[str, object]:
    """What of ``overrides`` reaches the PD baseline: the plant's values only.

    A controller value given for the study's configurations (say ``ctrl.Gamma0``) would turn
    PD adaptive and skew every ratio; the baseline stays ``Kv r - Kf z'``.
    """
    return {k: v for k, v in overrides.items() if not k.startswith("ctrl.")}


# ------------------------------------------------------------------ samples
def gains_samples(configs: Sequence[Mapping[str, float]], plants: Sequence[str] = DEFAULT_PLANTS,
                  base: str = "composite") -> List[Sample]:
    """The study's tasks: every configuration on every plant, plus the runs it is compared with.

    Per plant, the baseline (:data:`BASELINE`) and the unchanged ``base``
    preset come first (``config`` ``"pd"`` and the preset's name), then the
    configurations ``g000``, ``g001``, ... (the base preset with the
    configuration's settings).
    """
    model, _ = lookup.controller(base)
    if model != "CompositeNNController":
        raise ValueError(f"the gains study varies the composite controller's settings; {base!r} is not one")
    if len(set(plants)) != len(plants):
        raise ValueError(f"plants repeated: {list(plants)}")
    resolved = {p: plant_parameters(p) for p in plants}
    samples = []
    compared = [(BASELINE, BASELINE)] + ([] if base == BASELINE else [(base, base)])
    for plant in plants:
        for config, controller in compared:
            samples.append(Sample(len(samples), "gains", controller, {"config": config, "plant": plant},
                                  resolved[plant], learning=LEARNING_SUMMARY))
    width = max(3, len(str(len(configs) - 1)))
    for c, settings in enumerate(configs):
        ctrl = fmu_parameters(settings)
        for plant in plants:
            samples.append(Sample(len(samples), "gains", base,
                                  {"config": f"g{c:0{width}d}", "plant": plant, **settings},
                                  resolved[plant], ctrl, learning=LEARNING_SUMMARY))
    return samples


# ------------------------------------------------------------------ scoring
def _worst(row: Mapping[str, object], ref: Mapping[str, object], metric: str) -> float:
    """Largest over the joints of ``row[metric_i] / ref[metric_i]`` (NaN if either is missing)."""
    ratios = []
    for i in (1, 2):
        a, b = row.get(f"{metric}_{i}"), ref.get(f"{metric}_{i}")
        if not (isinstance(a, float) and isinstance(b, float)) or not (b > 0.0) or math.isnan(a):
            return math.nan
        ratios.append(a / b)
    return max(ratios)


def add_ratios(rows: Sequence[Dict[str, object]]) -> None:
    """Add ``error_ratio`` and ``effort_ratio`` (last period, worst joint, over the baseline) in place."""
    baseline = {r["plant"]: r for r in rows if r.get("config") == BASELINE}
    for row in rows:
        ref = baseline.get(row["plant"], {})
        ok = row["status"] == "ok"
        row["error_ratio"] = _worst(row, ref, "rms_e_last") if ok else math.nan
        row["effort_ratio"] = _worst(row, ref, "rms_tau_last") if ok else math.nan


def rank(rows: Sequence[Mapping[str, object]], select: Sequence[str] = DEFAULT_SELECT,
         effort_limit: float = EFFORT_LIMIT) -> List[Dict[str, object]]:
    """Configurations ordered best first.

    A configuration is *admissible* when it stays bounded on every plant, its
    effort on the selection plants is at most ``effort_limit`` times PD's, and
    its error falls (or holds, 1 % tolerance) in every period on the
    selection plants. Its *score* is its worst error ratio over the selection
    plants; *held_out* the worst over the other plants. Admissible
    configurations come first, each group by score.

    Returns
    -------
    list of dict
        ``config``, the settings, ``score``, ``held_out``, ``effort`` (worst
        effort ratio, selection plants), ``learning`` (worst last / first
        ratio, selection plants), ``admissible``, ``plants`` (config's rows by
        plant).
    """
    groups: Dict[str, List[Mapping[str, object]]] = {}
    for row in rows:
        if row.get("config") != BASELINE:
            groups.setdefault(str(row["config"]), []).append(row)
    ranked = []
    for config, mine in groups.items():
        chosen = [r for r in mine if r["plant"] in select]
        others = [r for r in mine if r["plant"] not in select]
        if not chosen:
            continue

        def worst(values):
            values = list(values)
            return math.nan if not values or any(math.isnan(v) for v in values) else max(values)

        score = worst(r["error_ratio"] for r in chosen)
        effort = worst(r["effort_ratio"] for r in chosen)
        learning = worst(max(r.get("learning_1", math.nan), r.get("learning_2", math.nan)) for r in chosen)
        admissible = (all(r["status"] == "ok" for r in mine) and not math.isnan(score)
                      and effort <= effort_limit
                      and all(r.get("monotone_1") and r.get("monotone_2") for r in chosen))
        settings = {k: v for k, v in mine[0].items() if k in {s.name for s in SPACE} or
                    k in SETTINGS}
        ranked.append({"config": config, **settings, "score": score,
                       "held_out": worst(r["error_ratio"] for r in others) if others else math.nan,
                       "effort": effort, "learning": learning, "admissible": admissible,
                       "plants": {r["plant"]: r for r in mine}})
    ranked.sort(key=lambda c: (not c["admissible"], math.inf if math.isnan(c["score"]) else c["score"]))
    return ranked


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def best_table(ranked: Sequence[Mapping[str, object]], top: int = 10) -> str:
    """Markdown table of the ``top`` configurations of :func:`rank`."""
    if not ranked:
        return "no configurations\n"
    summary = ("config", "score", "held_out", "effort", "learning", "admissible", "plants")
    settings = list(dict.fromkeys(k for c in ranked for k in c if k not in summary))
    head = ["rank", "config", *settings, "score", "held-out", "effort", "learning", "admissible"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for n, c in enumerate(ranked[:top], start=1):
        # the unchanged base preset has no settings of its own: "-" is its preset value
        cells = [str(n), c["config"], *(_fmt(c.get(k, "-")) for k in settings),
                 _fmt(c["score"]), _fmt(c["held_out"]), _fmt(c["effort"]), _fmt(c["learning"]),
                 _fmt(c["admissible"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ figures
def plot_settings(rows: Sequence[Mapping[str, object]], out: Path) -> List[Path]:
    """Error ratio against each varied setting, coloured by plant; and error against effort.

    Diverged runs are drawn as crosses along the top edge.
    """
    plt = pyplot()
    out = Path(out)
    studied = [r for r in rows if str(r.get("config", "")).startswith("g")]
    plants = list(dict.fromkeys(r["plant"] for r in rows))
    colors = {p: f"C{n % 10}" for n, p in enumerate(plants)}
    varied = [name for name in dict.fromkeys(k for r in studied for k in r
                                             if k in SETTINGS)
              if len({r[name] for r in studied}) > 1]
    paths = []
    if varied:
        cols = min(3, len(varied))
        nrows = -(-len(varied) // cols)
        fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.3 * nrows), squeeze=False)
        for ax, name in zip(axes.flat, varied):
            for plant in plants:
                mine = [r for r in studied if r["plant"] == plant]
                ok = [r for r in mine if np.isfinite(r["error_ratio"])]
                bad = [r for r in mine if not np.isfinite(r["error_ratio"])]
                ax.scatter([r[name] for r in ok], [r["error_ratio"] for r in ok], s=12, alpha=0.7,
                           color=colors[plant], label=plant)
                if bad:
                    ax.scatter([r[name] for r in bad], [0.97] * len(bad), marker="x", s=20,
                               color=colors[plant], transform=ax.get_xaxis_transform())
            setting = next((s for s in SPACE if s.name == name), None)
            values = [r[name] for r in studied]
            if (setting is None or setting.log) and min(values) > 0 and max(values) / min(values) > 20:
                ax.set_xscale("log")
            ax.set_yscale("log")
            ax.axhline(1.0, color="k", lw=0.8)
            ax.axhline(0.5, color="k", lw=0.8, ls="--")
            ax.set_xlabel(name)
            ax.set_ylabel("last-period RMS |e| / PD's")
            ax.grid(alpha=0.3, which="both")
        for ax in list(axes.flat)[len(varied):]:
            ax.set_visible(False)
        axes.flat[0].legend(fontsize=7, loc="lower left")
        fig.suptitle("Gains study: error against each setting (worst joint; x: diverged; "
                     "solid: PD, dashed: half of PD)", fontsize=10)
        paths.append(save_figure(fig, out / "gains_settings.png"))
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for plant in plants:
        mine = [r for r in studied if r["plant"] == plant and np.isfinite(r["error_ratio"])]
        ax.scatter([r["effort_ratio"] for r in mine], [r["error_ratio"] for r in mine], s=12, alpha=0.7,
                   color=colors[plant], label=plant)
    ax.axvline(EFFORT_LIMIT, color="k", lw=0.8, ls="--")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("last-period RMS |tau| / PD's (worst joint)")
    ax.set_ylabel("last-period RMS |e| / PD's (worst joint)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title("Error against effort (bounded runs)")
    paths.append(save_figure(fig, out / "gains_effort.png"))
    return paths


def write_best(ranked: Sequence[Mapping[str, object]], out: Path, select: Sequence[str],
               plants: Sequence[str], base: str, periods: int) -> List[Path]:
    """``best.md`` (the ten best configurations and their rows per plant) and ``best.json``."""
    out = Path(out)
    held = [p for p in plants if p not in select]
    lines = [f"Configurations of `{base}` ranked on {', '.join(select)} (score: worst last-period RMS |e| "
             f"over PD's, over joints and those plants), after {periods} period{'s' * (periods != 1)}; held-out plants: "
             f"{', '.join(held) or 'none'}. Admissible: bounded on every plant, effort (RMS |tau| over PD's) "
             f"<= {EFFORT_LIMIT:g} and the error falling (1 % tolerance) every period on the selection "
             f"plants. learning: worst last / first period RMS |e|.\n", best_table(ranked)]
    for n, c in enumerate(ranked[:3], start=1):
        lines.append(f"\n#{n} {c['config']} by plant:\n")
        lines.append("| plant | RMS e1 P1 | RMS e1 last | RMS e2 P1 | RMS e2 last | error / PD | effort / PD "
                     "| falling | status |")
        lines.append("|---|---|---|---|---|---|---|---|---|")
        for plant, r in c["plants"].items():
            falling = bool(r.get("monotone_1")) and bool(r.get("monotone_2"))
            lines.append(f"| {plant}{'' if plant in select else ' (held out)'} | {_fmt(r['rms_e_first_1'])} "
                         f"| {_fmt(r['rms_e_last_1'])} | {_fmt(r['rms_e_first_2'])} | {_fmt(r['rms_e_last_2'])} "
                         f"| {_fmt(r['error_ratio'])} | {_fmt(r['effort_ratio'])} | {_fmt(falling)} "
                         f"| {r['status']} |")
    write_text(out / "best.md", "\n".join(lines) + "\n")
    write_json(out / "best.json", [{k: v for k, v in c.items() if k != "plants"} for c in ranked])
    return [out / "best.md", out / "best.json"]


# ------------------------------------------------------------------ the sweep kind
def _ratio(x) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.3f}x"


@dataclass(frozen=True)
class GainsSweep(SweepKind):
    """The configurations (``n`` random draws of seed ``seed``, or ``grid``) of ``base`` on ``plants``,
    ranked on ``select``, for ``periods`` periods of the reference."""

    configs: Tuple[Dict[str, float], ...]
    plants: Tuple[str, ...] = DEFAULT_PLANTS
    select: Tuple[str, ...] = DEFAULT_SELECT
    base: str = "composite"
    periods: int = DEFAULT_PERIODS
    grid: Optional[Mapping[str, Sequence]] = None
    name = "gains"
    title = "the gains study"

    @classmethod
    def from_options(cls, *, samples: Optional[int] = None, seed: int = 0,
                     grid: Optional[Mapping[str, Sequence]] = None, plants: Optional[Sequence[str]] = None,
                     select: Optional[Sequence[str]] = None, base: str = "composite",
                     periods: Optional[int] = None, controllers=None, inertias=None, arm=None,
                     **others) -> "GainsSweep":
        if not lookup.varies(arm, cls.name):
            raise ValueError("the gains study varies the paper's arm; on a robot, sweep payload")
        if controllers or inertias:
            raise ValueError("the gains study takes --base (the preset it varies), not --controller/--inertia")
        plants = list(plants or DEFAULT_PLANTS)
        select = list(select or [p for p in DEFAULT_SELECT if p in plants] or plants[:1])
        unknown = [p for p in select if p not in plants]
        if unknown:
            raise ValueError(f"selection plants {unknown} are not among the plants run {plants}")
        return cls(tuple(configurations(samples, seed, grid)), tuple(plants), tuple(select), base,
                   DEFAULT_PERIODS if periods is None else periods, grid)

    def samples(self) -> List[Sample]:
        return gains_samples(self.configs, list(self.plants), self.base)

    def stop_time(self, given: Optional[float]) -> float:
        """``periods`` whole periods of the paper's reference; a horizon of one's own is refused."""
        if given is not None:
            raise ValueError("the gains study runs whole periods: give --periods, not --stop-time")
        return horizon(self.periods)

    def referenced_stop_time(self, stop_time: float, reference) -> float:
        """``periods`` whole periods of a user's reference (of 20 s if it has no period)."""
        return stop_time if reference.period is None else horizon(self.periods) * reference.period / PERIOD

    def overridden(self, samples: List[Sample], overrides: Mapping[str, object]) -> List[Sample]:
        """The configurations with ``overrides``, the PD baseline with their plant values only."""
        pd_only = baseline_overrides(overrides)
        return [s.with_overrides(pd_only if s.controller == BASELINE else overrides) for s in samples]

    def choose(self, variable):
        instance, _, name = variable.partition(".")
        if instance == "plant":
            return "choose the plants with --plant (a scenario or NAME=VALUE, such as --plant K=50)"
        setting = name.split("[", 1)[0]
        if self.grid:
            return f"give its values in --grid {setting}=V1,V2,..."
        return (f"the random draws set it: give the values to try with --grid {setting}=V1,V2,... "
                f"(a grid replaces the draws)")

    def report(self, rows, out, stop_time):
        add_ratios(rows)
        ranked = rank(rows, list(self.select))
        files = plot_settings(rows, out)
        files += write_best(ranked, out, list(self.select), list(self.plants), self.base, self.periods)
        return files, {"base": self.base, "periods": self.periods, "plants": list(self.plants),
                       "select": list(self.select),
                       "best": [{k: v for k, v in c.items() if k != "plants"} for c in ranked[:5]]}

    @staticmethod
    def lines(info):
        lines = []
        for n, c in enumerate(info.get("best", []), start=1):
            settings = ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                                 for k, v in c.items()
                                 if k not in ("config", "score", "held_out", "effort", "learning", "admissible"))
            lines.append(f"  #{n} {c['config']}{'' if c['admissible'] else ' (not admissible)'}: error "
                         f"{_ratio(c['score'])} of PD's on {', '.join(info['select'])}, {_ratio(c['held_out'])} "
                         f"held out; effort {_ratio(c['effort'])}; {settings}")
        return lines
