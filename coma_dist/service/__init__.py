"""Pieces both daemons share: process set-up (threads, signals) and rate-limited logs."""
