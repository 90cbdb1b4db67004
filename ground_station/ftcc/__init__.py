"""Fault-tolerant cooperative control (paper §3): the pure building blocks.

* :mod:`.shapes` — formation shape library (Fig. 5) and slot geometry;
* :mod:`.assignment` — optimal survivor → slot assignment (``distance`` or CAPT ``squared_distance``);
* :mod:`.replanner` — motion re-coordination after a degrading fault (Eq. 18 or time-scaling);
* :mod:`.collision` — impedance collision avoidance (§3.2) and a CBF safety filter (OSQP);
* :mod:`.supervisor` — FDD report screening and the nominal/degraded/removed state machine.
"""
