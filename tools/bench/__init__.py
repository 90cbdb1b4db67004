"""Benchmarks of the ground station, measured the way the program runs (``python -m tools.bench``).

* :mod:`tools.bench.teams` — experiment configs for a leader and ``n`` followers (any ``n``);
* :mod:`tools.bench.naive` — the obvious alternatives the optimised code is compared with, in the same run;
* :mod:`tools.bench.suite` — the benchmarks (component micro-benchmarks, tick compute, lockstep speed)
  and the report (``docs/benchmarks.md``);
* ``__main__`` — the command line (``--quick`` for a smoke run of a few seconds).
"""
