"""The learner daemon (coma-learner) and the DE coordinator: arrive with the distributed service."""
