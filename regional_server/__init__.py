"""Regional server processes (layer 2 federated learning, Algorithm 1): the asynchronous
Byzantine-robust buffer, the threat score (eq. 4), model broadcasts, failover to a
standby, and the global merge across regions."""
