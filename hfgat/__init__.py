"""HF-GAT: hierarchical federated graph attention for UAV swarm collision avoidance.

This package is the shared core that every process imports (wire messages, key
expressions, configuration loading, Zenoh session helpers) plus the launcher
and the ``hfgat`` command line.
"""

__version__ = "0.1.0"
