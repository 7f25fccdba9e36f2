"""Pieces around the daemons: process set-up (threads, signals), the health / metrics HTTP server,
rate-limited logs, and the local-cluster launcher (``coma train`` without ``--inline``) that starts
them as subprocesses."""
