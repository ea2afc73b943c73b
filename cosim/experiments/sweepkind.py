"""What a kind of sweep is: its samples, its horizon, its figures and its summary.

:func:`cosim.experiments.sweep.sweep` runs any kind the same way (overrides,
a user's reference, the journal, the runs, the table); a kind module
(:mod:`~cosim.experiments.robustness`, :mod:`~cosim.experiments.stiffness`,
:mod:`~cosim.experiments.payload`, :mod:`~cosim.experiments.gains`) says
only what is its own, as a subclass of :class:`SweepKind`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

from ..fmi.atomic import replaced
from .metrics import SETTLED_FROM
from .scenarios import STOP_TIME


class SweepKind:
    """A sweep kind with its options; subclasses set :attr:`name`, :attr:`title`, :meth:`samples`
    and :meth:`choose`.

    Built from the options of ``flexcosim sweep`` by :meth:`from_options`,
    which refuses the options of other kinds.
    """

    #: The kind's name on the command line and in the rows' ``kind`` column.
    name = ""
    #: What the messages call it: "the stiffness sweep".
    title = ""

    @classmethod
    def from_options(cls, **options) -> "SweepKind":
        """This kind from ``sweep()``'s options (those of other kinds refused or ignored)."""
        raise NotImplementedError

    def samples(self) -> list:
        """The sweep's :class:`~cosim.experiments.tasks.Sample` list, ids 0, 1, ..."""
        raise NotImplementedError

    def varied(self) -> Tuple[str, ...]:
        """The FMU variables this kind sets run by run, ``("plant.K[1]", "plant.K[2]", ...)``.

        Those its samples set (:attr:`Sample.plant
        <cosim.experiments.tasks.Sample>` and ``settings``), in the order they
        first appear, so that what a kind varies is never declared apart from
        what it does.
        """
        names: Dict[str, None] = {}
        for s in self.samples():
            names.update(dict.fromkeys(f"plant.{k}" for k in s.plant))
            names.update(dict.fromkeys(f"ctrl.{k}" for k in s.settings))
        return tuple(names)

    def choose(self, variable: str) -> str:
        """How a user gives the values of ``variable`` (one of :meth:`varied`) to this kind instead."""
        raise NotImplementedError

    def stop_time(self, given: Optional[float]) -> float:
        """The horizon [s] of every run: ``given``, else 40 s."""
        return STOP_TIME if given is None else given

    def referenced_stop_time(self, stop_time: float, reference) -> float:
        """The horizon on a user's ``reference`` (a parsed one): ``stop_time`` unchanged."""
        return stop_time

    def overridden(self, samples: list, overrides: Mapping[str, object]) -> list:
        """``samples`` with ``overrides`` (``{"plant.K[1]": 300, "ctrl.k": 0.01}``) applied to every one."""
        return [s.with_overrides(overrides) for s in samples]

    def report(self, rows: List[Dict[str, object]], out: Path, stop_time: float
               ) -> Tuple[List[Path], Dict[str, object]]:
        """The kind's files (figures) in ``out`` and summary entries, from the sweep's ``rows``.

        ``rows`` may gain columns here, before the table is written.
        """
        return [], {}

    @staticmethod
    def lines(info: Mapping[str, object]) -> List[str]:
        """The kind's lines of the human-readable summary ``info``."""
        return []


def refuse(options: Mapping[str, object], names: Sequence[str], message: str) -> None:
    """Raise ``ValueError(message)`` when one of ``names`` is given in ``options`` (not None or empty)."""
    if any(options.get(name) not in (None, [], (), {}) for name in names):
        raise ValueError(message)


def element_base(name: str) -> str:
    """``"plant.K[1]"`` -> ``"plant.K"``: the array an element belongs to (a scalar's own name)."""
    return name.split("[", 1)[0]


def refused_set(study: SweepKind, given: Sequence[Tuple[str, str]]) -> Optional[str]:
    """The one-line refusal of a ``--set`` of what ``study`` varies, or None if there is none.

    A value set on every run on top of the kind's would replace the varied
    value in every run while the rows still reported the varied one: a sweep
    that does not sweep.

    Parameters
    ----------
    study : SweepKind
    given : sequence of (str, str)
        ``(variable, text)``: a ``--set``'s variable (``"plant.K"``, the
        array's bare name that sets every element, or ``"plant.K[1]"``) and
        how it was written (``"plant.K=50"``).

    Returns
    -------
    str or None
        ``"--set plant.K=50: the stiffness sweep varies plant.K[1], plant.K[2]; <how to vary it>"``.
    """
    varied = study.varied()
    for variable, text in given:
        hit = next((v for v in varied if variable in (v, element_base(v))), None)
        if hit is not None:
            array = [v for v in varied if element_base(v) == element_base(hit)]
            return f"--set {text}: {study.title} varies {', '.join(array)}; {study.choose(hit)}"
    return None


def error_metric(stop_time: float) -> Tuple[str, str]:
    """``(metric, window)`` a sweep of horizon ``stop_time`` reports: over t >= 5 s, or the whole run.

    A horizon that ends before the metric window has no samples in it. Such a
    sweep (a quick try of a set-up) reports the whole run's error instead,
    said so in every label, rather than NaN or a refusal: ``flexcosim run``
    answers a short run the same way.
    """
    if stop_time > SETTLED_FROM:
        return "rms_e_settled", f"t >= {SETTLED_FROM:g} s"
    return "rms_e", f"whole run; the runs end before t = {SETTLED_FROM:g} s"


def pyplot():
    """matplotlib's pyplot on the file-only Agg backend (sweeps run without a display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> Path:
    """Lay ``fig`` out, write it to ``path`` (110 dpi, whole or not at all) and close it.

    The format is the suffix's (``.png``); the file is written aside and
    renamed (:func:`cosim.fmi.atomic.replaced`), and an ``OSError`` names it.
    """
    import matplotlib.pyplot as plt

    try:
        fig.tight_layout()
        with replaced(path, "wb") as stream:
            fig.savefig(stream, dpi=110, format=Path(path).suffix[1:])
    finally:
        plt.close(fig)
    return Path(path)


def legend_if_any(ax, **kwargs) -> None:
    """A legend on ``ax`` when something on it has a label (an empty panel warns otherwise)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kwargs)
