"""Sensors: what turns the true state into raw data (camera frames, the board, B-scans)."""
