"""The protocol conformance suite: the same tests against the emulated slaves, a `legnet slaves` process or a real bench
board, chosen by ``--legnet-target URL`` (a pytest plugin, entry point ``legnet``). See docs/hil.md."""
