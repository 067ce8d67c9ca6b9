"""Shared test setup: this folder is on sys.path, so test modules import ``udp_ports``."""
