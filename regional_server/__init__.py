"""Regional server processes (layer 2 federated learning, Algorithm 1).

Not implemented yet: this package is a placeholder in the layout; the asynchronous
Byzantine-robust aggregation, threat score and adaptive privacy arrive with issue 4.
"""
