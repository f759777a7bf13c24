"""Emulated bench boards that run real firmware (the AVR reference slave on simavr)."""
