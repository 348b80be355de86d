"""UAV agent processes: one OS process per UAV, forked from a server that preloaded
torch and zenoh; the per-tick loop observation -> decision -> action + broadcast."""
