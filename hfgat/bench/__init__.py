"""The benchmarks (``hfgat bench ...``): each writes NAME.json (and most a figure NAME.png
beside it), one module per family over one harness.

- ``harness``: provenance, writing results, CPU pinning and the measures of the machine;
- ``swarm``: ``scale``, ``realtime`` (over the messaging floor), ``layers``;
- ``avoidance``: ``avoidance``;
- ``federated``: ``federated`` and ``aggregate``; ``privacy``: the privacy-utility study;
- ``ledger``: ``ledger``, over ``consensus`` (its network conditions, the consensus model,
  ``bench consensus``), ``audit`` (the audit overhead, ``bench ledger-audit``) and
  ``peernet`` (a router and ledger peers on loopback).

Timings are of this machine at the time of the run; compare ratios within one run, not
across machines.
"""
