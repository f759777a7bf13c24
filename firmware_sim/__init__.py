"""Slave firmware model and strain sources (sans-I/O; imports only protocol/)."""
