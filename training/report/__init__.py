"""The safety report, the README's main job: the paper's experiments, run and measured.

``cerg-gym report [--quick] [--out DIR]`` runs the suite (TwoLinkWall: joint-space and end-effector CERG
against no CERG; PandaWallSlide: CERG against ERG; PandaWipe: CERG at three ``E_max``, ERG, impedance;
PandaPush: CERG, ERG, impedance gentle and slow; Panda episodes from nominal and distant starts) and
writes ``report.md``, ``report.html``, ``results.json``, PNG figures and a rendered frame of each task.

Every number comes from simulated episodes; the centre is the paper's Table 1, each cell a rate over
the episodes, beside the paper's check marks. Outputs go to a staging directory first and replace the
target files only when everything was written, so an interrupted run leaves no half-written report.

The package: ``suite`` (the runs, and their episodes as jobs for a process pool or Ray), ``two_link_experiment``
(the RR arm's cases and figures), ``tables`` (Table 1, the runs' table, the two-link section and the notes on
the cells that differ from the paper), ``figures`` (the Panda tasks' plots and rendered frames) and ``write``
(:func:`~cerg_gym.training.report.write.write_report`: all of it into ``report.md``, ``report.html`` and
``results.json``).
"""
