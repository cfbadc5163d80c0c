"""What benchmarks, tests and the CLI share to drive the system from outside.

:mod:`harness.launch` starts ``haptinet serve`` and ``haptinet agent`` as processes on loopback
(with the bench login); :mod:`harness.parallel` maps independent trials over worker processes;
:mod:`harness.progress` draws a progress line. A leaf: it imports neither ``haptinet/`` (the
composition root, which uses it) nor ``bench/`` (which uses it too), so neither ever imports the
other through it.
"""
