"""The experiments: the paper's scenarios, and a robot's, run through the engine on the project's FMUs.

The arms and what runs on them:

* ``arms``: the arm an experiment runs on (:class:`~cosim.experiments.arms.PaperArm`,
  the paper's two-link arm, or :class:`~cosim.experiments.arms.RobotArm`, a
  robot from a URDF) with its scenarios, controllers and FMUs; the
  controllers are the one registry :mod:`controller_fmu.presets`;
* ``scenarios``: the paper's scenarios, horizon and communication step;
* ``references``: a user's reference (``--reference``);
* ``overrides``: the ``--set`` values, checked against the FMUs;
* ``metrics``: the tracking figures; ``periods``: the same per period of the reference;
* ``studysim``: the study simulator, many two-link loops in one compiled call (``--engine compiled``);
* ``runs``: one scenario x controller through our master, and the reports of all;
* ``container``: the loop as one FMU; ``demo``: the ``flexcosim demo`` run.

The studies, on dask.distributed:

* ``lookup``: the studies' one view of the arms and the controller registry;
* ``tasks``: a sweep's task (:class:`~cosim.experiments.tasks.Sample`) and its run;
* ``execution``: where tasks run (in process, a local cluster, a scheduler);
* ``journal``: a study's rows as they arrive, read back to resume;
* ``tables``, ``jsonio``: the row tables and strict JSON the studies write;
* ``sweep``: ``flexcosim sweep KIND``; each kind a module, on the interface of
  ``sweepkind``: ``robustness``, ``stiffness``, ``gains``, ``payload``;
* ``learning``: ``flexcosim learn``, learning curves;
* ``longrun``: the long-run adaptation study.
"""
