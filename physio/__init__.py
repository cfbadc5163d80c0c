"""Physiological channels (docs/design.md §10): EEG engagement and inter-participant sEMG
coherence recorded on the trial clock.

The analysis (:mod:`physio.engagement`, :mod:`physio.coherence`, :mod:`physio.report`), the
synthetic signals (:mod:`physio.signals`) and the container (:mod:`physio.xdf`) are pure
functions of arrays: no I/O but the file they are handed, no clock. Only :mod:`physio.capture`
(LSL inlets) and :mod:`physio.emulate` (LSL outlets) touch the network. This package imports
none of ours; the device agent, the server and the benchmarks import it.
"""
