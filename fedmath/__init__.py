"""The maths of layer-2 federated learning that the UAVs and the regional servers share:
robust aggregation (trimmed mean, FedAvg, anomaly and drift scores), the threat score
and adaptive epsilon (eqs. 4-6), and differential privacy (clipping, Gaussian release,
the RDP accountant). Pure functions over numpy arrays; no process, no transport."""
