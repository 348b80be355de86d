"""The world process: ground truth dynamics, scenarios, sensing, the radio channel,
collisions, mission metrics and the clock."""
