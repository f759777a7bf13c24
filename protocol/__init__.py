"""LegNet wire protocol: symbol coding, frames, management, cycle schedule and budget. Pure: no I/O, no asyncio."""
