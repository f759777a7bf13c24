"""Host-side estimators (numpy/scipy; no asyncio, no transports)."""
