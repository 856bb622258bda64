"""The paper's Figures 7 to 12 as experiments: ``mamtp experiment figN|all``.

``spec`` (the figures, the profiles smoke / quick / paper, the time estimate), ``run`` (the
command: the figures' sweep files of ``configs/experiments/`` run on the sweep layer), and
``figures`` (``figN.json``, ``figN.md`` and ``figN.png`` from a sweep folder's results).
See ``docs/experiments.md``.
"""
