"""``herdsman compare``: the paper's robustness comparison of robot types, on one course.

Point masses, diff drives, hoppers and bicyclists run the same navigation on the same
course shape (scaled to each type's speed) and the figures say how well each realises
what navigation asks: time outside the course, spacing error relative to D, the lag
between requested and realised velocity (for hoppers also in hops), and falls.

* :mod:`herdsman.service.comparison.lag`: the lag estimator and the loop observer that
  records requested and realised velocity (and hops);
* :mod:`herdsman.service.comparison.scenario`: one team per type, scaled from one
  reference scenario;
* :mod:`herdsman.service.comparison.report`: the figures of every type, as JSON, a
  markdown table and a bar plot;
* :mod:`herdsman.service.comparison.command`: the command line.
"""
