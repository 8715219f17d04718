"""Traffic backends (highway-env, SUMO) and scenario loading; backends return snapshots only."""
