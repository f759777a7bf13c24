"""The one error type a misbehaving peer or a malformed frame raises (SPEC.md section 9)."""


class ProtocolError(ValueError):
    """A frame or symbol that violates SPEC.md.

    ``clause`` names the SPEC.md clause that was violated, so a log line or a conformance report can cite it.
    Decoders raise this and nothing else for bad input (SPEC 9.1).
    """

    def __init__(self, message: str, clause: str = ""):
        super().__init__(f"{message} (SPEC {clause})" if clause else message)
        self.clause = clause
