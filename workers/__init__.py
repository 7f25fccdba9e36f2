"""The rollout worker daemon (coma-worker): arrives with the distributed service."""
