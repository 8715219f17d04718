"""The driving environment: observation, reward and metrics computed from snapshots."""
